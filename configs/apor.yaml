# Paper scale (Table I): every profile in profiles/ x 3 users x 5 rooms x 6 arrangements of up to 20 objects.
name: apor
seed: 20260101
users_per_profile: 3
rooms: [kitchen, bathroom, living_room, bedroom, office]
abstention_ratio: 0.4
generation:
  arrangements_per_env: 6
  max_objects: 20
  profile_checks: report   # the paper: structural validation only; signatures measured, not enforced
