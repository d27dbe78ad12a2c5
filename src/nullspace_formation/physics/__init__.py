"""The paper's physics, per robot and per pair: the layouts, geometry, potential, kinematics, reference and obstacle motions, sensing, and the controller (compiled helpers, no batch axis)."""
