"""Hardware: the interfaces every backend implements (:mod:`.interfaces`) and the built-in backends (:mod:`.backends`)."""
