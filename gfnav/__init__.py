"""gfnav: gyro-free inertial navigation with accelerometer arrays.

Conventions (once, for the whole package): SI units; quaternions scalar-first
Hamilton, body→navigation; a non-rotating navigation frame with a user-given
gravity vector (zero for the paper's inertial case); body-frame angular rate ω
and specific force f at the body reference point.

Data flow: array (:mod:`gfnav.geometry`) + errors (:mod:`gfnav.sensor_model`)
+ motion (:mod:`gfnav.motion`) → outputs (:mod:`gfnav.simulation`) → solver
(:mod:`gfnav.solvers`) → mechanization (:mod:`gfnav.strapdown`) → filter →
results.  Importing gfnav loads only numpy.
"""

from gfnav.compile_cache import ensure_cache_dir

__version__ = "0.1.0"

ensure_cache_dir()  # before numba loads: a cache directory it can write to
