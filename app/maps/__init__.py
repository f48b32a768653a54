"""Reference maps: storage, FAISS index, generations, importers (no web code)."""
