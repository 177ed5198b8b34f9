"""Recordings from outside pwmp: rosbag2 folders (sqlite3 and MCAP storage), MCAP files
with ROS 2 messages, vendor CSV/parquet logs with a column mapping (currents scaled to
torques, irregular stamps resampled), and the ROS 2 messages themselves (JointState in,
DiagnosticArray out; CDR by ``rosbags``).

Sits on :mod:`pwmp.models.core`; ``rosbags`` and ``pyarrow`` are imported only where
they are needed (``pip install 'pwmp[ros]'``, ``'pwmp[logs]'``).
:func:`pwmp.models.io.load.load_any` is the one entry the verbs use.
"""
