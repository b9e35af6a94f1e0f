"""The floclab engine: scene, DEM integrator, flocs, analysis and laws."""
