"""What a run leaves behind, in forms people read: figures, CSV/NumPy exports of
recordings, and the measured tables of ``docs/``.
"""
