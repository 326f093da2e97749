"""The ddenrich test suite: a package, so that its helper modules (scenes, synthetic, builders,
meshfiles) are imported by name (``from tests.scenes import tiny_cube``)."""
