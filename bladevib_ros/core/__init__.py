"""The instrument: pure numpy/OpenCV/SciPy, no rclpy, no I/O.

Each stage is a small object with an ``update(...)`` per frame or window so that
a node, ``bladevib analyze``, a benchmark and a test drive the same code.
"""
