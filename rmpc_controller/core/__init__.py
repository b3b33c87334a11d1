"""The algorithm of the paper, numpy only: no ROS, CAN or plotting imports here."""
