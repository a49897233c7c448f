# A few minutes on a 2-core CPU with the embedded model: every profile x 1 user x kitchen x 3 arrangements of up to 10 objects.
name: apor-mini
seed: 20260101
users_per_profile: 1
rooms: [kitchen]
abstention_ratio: 0.4
generation:
  arrangements_per_env: 3
  max_objects: 10
  max_repairs: 1     # one re-prompt of a broken answer, not two: tiny CPU models rarely fix one anyway
  max_restarts: 1
llm:
  concurrency: 2
  max_tokens: 400
