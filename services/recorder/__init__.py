"""The MCAP recorder, bag info and replay (issue 7)."""
