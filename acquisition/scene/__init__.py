"""The scene: the config and its schema, the object's shapes, materials, loading patterns and mesh sizes."""
