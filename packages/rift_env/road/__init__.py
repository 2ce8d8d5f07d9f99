"""Roads: the lane graph, lane geometry and paths, reference lines and the drivable area."""
