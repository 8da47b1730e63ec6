"""`--backbone openvla_oft`: an OpenVLA-OFT checkpoint run as OFT's own LIBERO evaluation runs it.

One job a module: `backbone` (the Backbone: load, query, checks), `preprocess` (OFT's image, prompt, proprio and
gripper conventions), `folder` (what a checkpoint folder must hold, checked before any worker starts), `heads` (the
L1 action head and proprio projector, rebuilt from their saved weights), `env` (does this environment hold OFT's
transformers fork).
"""

from harness.plugins.openvla_oft.backbone import OFTParams, OpenVLAOFT

__all__ = ["OFTParams", "OpenVLAOFT"]
