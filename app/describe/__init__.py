"""How a photo is described for a map and for a query: the detectors and their presets
(``config``), the preparation of a photo (``photo_prep``: working width, CLAHE), its local
features, histogram and HOG (``extract``), whole-image descriptors (``global_desc``: HOG,
VLAD) and many photos at once (``pool``). No storage: ``app.maps`` stores what this makes.
"""
