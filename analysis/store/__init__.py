"""Storage: the realization file format (netCDF) and the results database."""
