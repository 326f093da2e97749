"""The fine solve: the hyperelastic contact problem, its stepping, solver options, fields and records."""
