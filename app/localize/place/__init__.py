"""Place recognition: which reference shows the query's place, verified, and how sure.

``recognize`` (search, fusion of appearance cues, verification of the shortlist, zoom,
decision) with its settings per detector (``settings``), the map's references as it reads
them (``references``), the appearance cues (``fusion``), the zoom step (``zoom``), the
decision rule (``decision``) and the place extent measured on the map's own photos
(``extent``).
"""
