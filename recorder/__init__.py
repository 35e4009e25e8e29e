"""Zenoh -> MCAP and Rerun recorder, crash recovery, the reading API and grasp metrics (recorder/FORMAT.md)."""
