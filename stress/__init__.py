"""Stressors: the channel bases (`stress.base`) and the built-in stressors."""
