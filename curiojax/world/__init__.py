"""The rooms: random rooms, poses and the robot's footprint (`scene`), scenes as JSON (`scene_json`) and
as a MuJoCo model (`mjcf`)."""
