"""Bridges: MCAP recorder, replayer, report and figures, MAVLink."""
