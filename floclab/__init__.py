"""floclab: flocculation of cohesive sediment in a cellular flow.

`floclab.engine` is the science (numba DEM, analysis, laws); `floclab.service`
the web service. The engine never imports the service.
"""

__version__ = "0.1.0"
