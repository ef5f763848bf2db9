"""Crank wheels of any pattern and real crank-signal captures: wheels as data, readers for
logic-analyzer, tooth-logger and fpem edge files, the engine controllers' tooth-by-tooth
decoder and a robust whole-capture decoder, tooth-error learning, ``fpem wheel``."""
