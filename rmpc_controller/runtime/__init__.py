"""Process and scheduling plumbing shared by the layers (standard library only)."""
