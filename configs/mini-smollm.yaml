# The mini preset on the other embedded model (SmolLM2-135M-Instruct), for the README's side-by-side fidelity figures.
name: apor-mini-smollm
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
  embedded_model: smollm2-135m
  concurrency: 2
  max_tokens: 400
