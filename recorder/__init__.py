"""Zenoh -> MCAP and Rerun recorder and the reading API (not built yet; see issue 3)."""
