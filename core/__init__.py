"""The bottom layer of MyoSeek: what both ``backend`` and ``hardware`` need.

Nothing here imports from ``backend`` or ``hardware``; both import from here. It holds the
project's exception root (:mod:`core.errors`) and the shared vocabulary of the two packages.
"""
