"""The seed's Box and Hover as mission files (package data: quadsitl fly finds them here) and the
pymavlink scripts that fly them (fly_mission.py, fly_guided.py; make_missions.py writes the files)."""
