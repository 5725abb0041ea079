"""Variable keys of the graph (DESIGN.md §3: from ``gtsam.symbol_shorthand``, no key arithmetic).

Keyframe k has a pose ``X(k)`` (``Pose3``: R_BtoG, p_BinG), a velocity ``V(k)`` (v_BinG, in
G) and an IMU bias ``B(k)`` (``imuBias.ConstantBias``: accelerometer, gyroscope).
"""

from gtsam.symbol_shorthand import B, V, X

__all__ = ["B", "V", "X"]
