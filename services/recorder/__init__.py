"""The MCAP recorder, bag info and replay."""
