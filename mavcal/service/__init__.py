"""One calibration session: its options (options.py) and input checks (inputs.py), the orchestration
(session.py), the bundle and its typed records (bundle.py, records.py), the attitude check, the report.
mavcal.fleet and mavcal.server build on it; it imports neither."""
