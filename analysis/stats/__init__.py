"""Statistics over ensembles: seed statistics, fits, the critical intensity,
microstructure, Voronoi cells and drive portraits.  Reads datasets, writes none."""
