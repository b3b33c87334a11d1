"""Command-line tools (console scripts) of rmpc_controller."""
