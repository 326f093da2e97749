"""ddenrich.descriptors: Hermite-moment site and deformation descriptors (numpy only).

See METHOD.md sections 1-6 (shared design) and docs/METHOD-NOTES.md.
"""
