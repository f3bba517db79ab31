"""A ray-casting simulator of indoor scenes seen by an omnidirectional camera."""
