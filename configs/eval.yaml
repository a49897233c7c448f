# `apor eval --config configs/eval.yaml`: the whole evaluation (EvalConfig in pipeline/apor/eval/config.py).
# A command-line flag (--models, --seeds, --limit, --tau, --variant, --generation-config) overrides its field.
models: [random, majority, tidybot-random, apricot-ni, cslm, pem, apollo]   # the paper's; `apor eval --list-models` lists all (cslm-json, apollo-live are ours)
seeds: [42, 43, 44, 45, 46]
# tau: 0.05               # APOLLO routes objects whose PEM margin p1 - p2 is below tau; unset = the dataset's
                          # (the paper's: 0.05 on APOR, 0.15 on PARSEC); set here, it holds on both
limit: null               # only the first N target arrangements (profile-interleaved); null = all
variant: null             # null = the dataset's reduced variant
pem:                      # the paper's hyper-parameters (Implementation details)
  dim: 32
  epochs: 60
  batch_size: 16
  lr: 0.01
  weight_decay: 0.001
  c_max: 8
  r_max: 6
cslm:                     # the paper's sampling (section "LLM-Based Models"), both CSLMs; max_reprompts is cslm-json's
  rules:     {temperature: 0.0, top_p: 1.0, max_tokens: 2048}   # rule extraction, per demonstration
  summary:   {temperature: 1.0, top_p: 1.0, max_tokens: 2048}   # the merged summary of a history
  placement: {temperature: 1.0, top_p: 1.0, max_tokens: 2048}   # CSLM's placement, APOLLO's fallback too
  max_reprompts: 2
tidybot:                  # TidyBot-Random as PARSEC's code runs it (the paper is silent)
  summary:   {temperature: 0.0, top_p: 1.0, max_tokens: 1024}
  placement: {temperature: 0.0, top_p: 1.0, max_tokens: 1024}
  seed: 42                # the one demonstration drawn per (user, target)
apricot:                  # APRICOT-NI as PARSEC's code runs it (the paper is silent)
  preference: {temperature: 1.0, top_p: 1.0, max_tokens: 2048}
  planning:   {temperature: 1.0, top_p: 1.0, max_tokens: 2048}
samples: per-scenario     # PARSEC's: every scenario its own sample of each temperature-1 step; `shared`: one
                          # sample per distinct prompt (fewer requests; a target's scenarios then share one draw)
parsec:                   # PARSEC's code (MIT): the code-form baselines (and apollo, via cslm) read its prompt texts
  source: https://github.com/kartikvrama/parsec.git
  commit: bf9f3688d81a6a6f440e08bc28392f8601e2a946   # a checkout must be at it; each file read is sha256-checked
  path: null              # a local checkout; null = the clone in ~/.cache/apor/parsec/<commit> (made once);
                          # APOR_PARSEC_DIR and --parsec override it
llm:                      # the eval endpoint; unset = the generation endpoint (APOR_EVAL_LLM_URL / _MODEL win)
  base_urls: null
  model: null
  system_role: keep       # system turns sent as such (PARSEC's); `merge` for a remote Gemma. Not inherited from
                          # the run preset; the embedded Gemma has no system role, so on it they are merged
generation_config: configs/apor.yaml   # the run preset: response cache, prompts, and the endpoint to fall back to
