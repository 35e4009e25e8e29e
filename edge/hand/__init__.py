"""The hand-controller: force-position hybrid mapping, hand profiles, drivers, safety (not built yet; see issue 6)."""
