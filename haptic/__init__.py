"""haptic: drivers, acquisition, dataset manager and classifiers for haptic object
recognition with a three-finger underactuated gripper (after Pastor et al., RA-L 2021)."""

__version__ = "0.1.0"
