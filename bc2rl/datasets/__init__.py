"""Writing and reading LeRobot datasets, HDF5 import/export, dataset info and replay."""
