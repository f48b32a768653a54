"""Reference maps: storage, FAISS index, importers and the synthetic scene (no web code)."""
