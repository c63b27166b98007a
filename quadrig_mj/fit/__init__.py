"""``quadrig fit``: a rig's free parameters fitted to a logged run with ``mujoco.sysid``.

:mod:`.logs` reads a log (quadrig's MCAP recordings, or CSV), :mod:`.core` fits and checks
(short segments re-initialised from the measured state: multiple shooting), :mod:`.write`
writes the fitted rig folder and its report. See ``docs/fit.md``.
"""

# Light constants (the CLI's help text reads them without importing mujoco).
#: The parameters a fit can free (:data:`quadrig_mj.fit.core.CATALOGUE` has them in this order).
PARAM_KEYS = ("Kf", "Kt", "lag", "damping", "friction", "com", "inertia", "b", "d")
#: What ``--params`` frees by default: everything but the inertias.
DEFAULT_PARAMS = ("Kf", "Kt", "lag", "damping", "friction", "com")
#: The default on a rotor-speed rig (the seed's): the aero coefficients b and d.
DEFAULT_PARAMS_ROTOR = ("b", "d")
#: Default segment length of the fit [s], and the horizon of ``--check`` [s].
FIT_HORIZON_S = 0.3
CHECK_HORIZON_S = 0.2
