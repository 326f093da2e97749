"""Meshing: the coarse and fine gmsh meshes, mesh files and the mesh views (arrays, XDMF)."""
