"""The robot backends: the interface (interface.py) and the things that move behind it."""
