"""A robot session's frames as one sequence: the motion model read from the map
(``motion``), what a frame's evidence weighs (``likelihood``) and the Bayes filter over the
map's references (``filter``).
"""
