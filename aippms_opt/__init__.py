"""aippms_opt: adaptive informative path planning with multimodal sensing."""

__version__ = "0.1.0"
