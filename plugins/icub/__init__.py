"""The iCub backend: a pure-Python asyncio YARP client and the iCub devices built on it (see docs/icub.md)."""
