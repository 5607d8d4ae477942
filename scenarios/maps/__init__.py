"""Imported road networks: the CARLA towns' OpenDRIVE maps (via py123d) and the crops scenes carry."""
