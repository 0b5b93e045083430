"""Actions: gaze, the embodied explanation on the face, and the verbal explanation."""
