"""A lab's real recordings -> the pipeline's raw layout (docs/raw-logs.md, docs/ingest.md).

``mfm ingest SRC... --map MAP.toml`` reads ROS 1 bags, ROS 2 bags (sqlite3 or MCAP) through
``rosbags`` and text tables (CSV or whitespace) through numpy, as a mapping file (TOML) says
which topic, field or column holds which signal, and writes MCAP files that every stage reads
like the testbeds' logs:

- ``experiment = "perturbation"``: a lab's own Chapter 2/3 sessions with trial events ->
  ``data_raw/tactile/<protocol>/session-NN.mcap`` (tactile.trials and everything after it);
- ``experiment = "presses"``: contacts against a force/torque reference, segmented from the
  force or PDC signal when the recording has no events -> ``data_raw/tactile/presses/*.mcap``
  (the ``tactile.presses`` stage evaluates the ICRA 2019 network on them).

Modules: mapping (the mapping file, checked), sources (bags and tables -> arrays), segment
(contacts from a signal), write (checks, MCAP, provenance, all-or-nothing), cli.
"""
