"""Built-in backbones: scripted (privileged expert, the default), zero, random, openvla_oft, lerobot."""
