"""The reference scorer: placement metrics, `apor score`, and the PEM baseline.

- `apor.eval.metrics`: pa_mix / pa_place / pa_abs per scenario and their macro aggregation.
- `apor.eval.score`: `score_predictions(dataset_dir, predictions_path)` -> `ScoreReport`.
- `apor.eval.pem`: the Personalized Embedding Model (numpy, CPU), batched over many models.

Submodules are imported on use (`from apor.eval.score import score_predictions`), so loading one
does not pull in the others.
"""
