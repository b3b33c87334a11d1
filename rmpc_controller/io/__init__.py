"""Bag reading and writing (rosbags only): below ros/ and tools/, above core/ only."""
