"""TK-STGN and the comparison models, datasets from recordings, training and serving (not built yet; see issue 5)."""
