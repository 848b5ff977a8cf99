"""Stereo-vision local path planning over rough, unknown ground.

The pipeline is a chain of pure stages (see README "How it works"):
recording -> stereo -> elevation -> terrain (chessboard) -> occupancy
-> decomposition -> planning.  Nothing here imports viser or the app.
"""

from pipeline.errors import InputError

__all__ = ["InputError"]
__version__ = "0.1.0"
