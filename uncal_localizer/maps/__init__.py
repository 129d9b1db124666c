"""Landmark maps: the params-file map, FRC field layouts, and the anonymous landmarks' index."""
