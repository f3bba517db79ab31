"""Global-appearance descriptors, registered by name."""
