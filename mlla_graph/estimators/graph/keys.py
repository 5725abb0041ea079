"""Variable keys of the graph: the letters of ``gtsam.symbol_shorthand`` and no key arithmetic
(a variable is named by its letter and index, never by an offset into a key range).

Keyframe k has a pose ``X(k)`` (``Pose3``: R_BtoG, p_BinG), a velocity ``V(k)`` (v_BinG, in
G) and an IMU bias ``B(k)`` (``imuBias.ConstantBias``: accelerometer, gyroscope). In the
absolute mode's landmark form, map landmark ``id`` is a ``Point3`` ``L(id)`` (in G). With
the VO calibration, ``C(k)`` is a ``Vector2`` (the VO's scale error, heading bias [rad]).
"""

from gtsam.symbol_shorthand import B, C, L, V, X

__all__ = ["B", "C", "L", "V", "X"]
