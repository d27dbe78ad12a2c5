"""Layout of the per-environment configuration row ``cfg`` (B, CFG_SIZE) read by the compiled core.

Every environment of a batch carries its own row, so one batch can mix scenarios (different gains, limits,
the ``dphi/dt`` switch of the paper's Fig. 12 ablation, ...). :mod:`nullspace_formation.scenarios.scenario` fills it.
"""

from __future__ import annotations

A = 0  # control-point offset a (m)
DT = 1  # control period (s)
K_F = 2  # shape gain, K_f = k_f I
K_P = 3  # posture gain, K_p = k_p I
K_PHI = 4  # potential gain
EPS = 5  # potential tilt (1/m)
LAM_J = 6  # damping of J_f^+ and J_p^+
LAM_PHI = 7  # damping of J_phi^+
USE_DPHIDT = 8  # 1.0: the controller uses dphi/dt (eq. 23); 0.0: the paper's Fig. 12 ablation
ROBOT_RV = 9  # potential parameters of a robot seen as an obstacle: r_v, l_o, p_o, r_o
ROBOT_L = 10
ROBOT_P = 11
ROBOT_RO = 12
LIMITS_ON = 13  # 1.0: clip |u| <= U_MAX, |omega| <= W_MAX
U_MAX = 14
W_MAX = 15
DYN_ON = 16  # 1.0: first-order dynamic model between command and velocity
DYN_SUBSTEPS = 17
TH1 = 18  # dynamic parameters th1..th6 at TH1..TH1+5
COLL_OBS = 24  # collision threshold robot - obstacle centre (m)
COLL_ROB = 25  # collision threshold robot - robot (m)
SENSING_ON = 26  # 1.0: the controller and the policy see delayed, noisy measurements (below)
NOISE_POS = 27  # std of the sensed robot positions (m)
NOISE_PSI = 28  # std of the sensed headings (rad)
NOISE_OBS = 29  # std of the sensed obstacle positions (m); > 0: obstacle velocities estimated (OBS_TRACK)
DELAY = 30  # measurement delay (control periods)
PAIR_ON = 31  # 1.0: inter-robot avoidance in the formation's primary task (controller.py; not in the paper)
OBS_TRACK = 32  # > 2: obstacles from the least-squares line through this many sensed positions, else the last
#                position and a finite difference (the default, 2; sensing.obstacle_track_1)
CFG_SIZE = 33
