"""Task scenes: the robot from its one spec with objects on their own joints (MjSpec)."""
