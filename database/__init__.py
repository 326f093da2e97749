"""ddenrich.database: the example database (one HDF5 file per scene, h5py)."""
