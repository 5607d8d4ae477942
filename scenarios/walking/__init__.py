"""Urban navigation (the Metis paper's second task, CityWalker-style): walking scenes on town maps.

``walkable`` (where a person may walk, shortest paths, pedestrian lights), ``simulate`` (a
social-force crowd around an expert walker), ``scenes`` (the recipes, assembly and self-checks)
and ``samples`` (CityWalker's 5-waypoint samples and their categories).
"""
