# An imported 3D-FRONT house (tools/import_3dfront.py writes DIR/scene.json): scene=front3d scene.path=DIR
# Targets are picked by category from the imported objects (alas/envs/layouts.py, build_front3d_pool).
defaults:
  - front3d_schema
  - _self_

name: front3d
path: null               # the import's output folder (holds scene.json and pieces/); required
room: null               # keep only this room's objects / walls / floor (a room instanceid); null: all
max_climb_height: 0.6    # m, climb targets above this are not used (wardrobes, tall cabinets)
