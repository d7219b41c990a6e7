"""Pedestrian Navigation System (PNS) of thesis §3.5 / Appendix D: acceleration-magnitude features,
step frequency, step detection, speed models, dead reckoning, walking direction, error bound."""
