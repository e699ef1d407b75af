"""Models shipped with haptic: ``lhf.pt`` (``--model lhf``) and its recipe card ``lhf.json``."""
