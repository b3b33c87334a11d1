"""Simulation: simulated CiA 402 drives and the robot plant."""
