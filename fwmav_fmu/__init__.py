"""fwmav-cosim physics: a hawkmoth-like flapping-wing MAV in longitudinal flight.

Wing kinematics (paper Eq. 1), quasi-steady blade elements with K(J) tables (Eqs. 2-3),
3-DOF rigid body (Eq. 4), periodic trim (Sec. 2.5), cycle-averaged linearisation (Eqs.
5-9), LQR with integral action and gain scheduling (Eqs. 10-17). No FMI here except in
``fwmav_fmu.slaves``.
"""
__version__ = "0.1.0"
