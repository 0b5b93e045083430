"""Hardware: the interfaces every backend implements, and the built-in backends."""
