"""Demonstrations from the harness's own episodes: captured in the worker (`recorder`), exported as a LeRobot
dataset after the run (`export`). A consumer of ordinary runs, never a second episode loop."""
