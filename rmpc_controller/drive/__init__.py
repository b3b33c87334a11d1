"""CAN side of the base: CiA 402 tables, one Elmo drive, the two-wheel base."""
