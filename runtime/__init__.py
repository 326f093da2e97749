"""ddenrich.runtime: the lightweight enrichment module a simulator imports (numpy + h5py)."""
