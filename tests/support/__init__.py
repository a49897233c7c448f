"""What the tests share: the test servers on 127.0.0.1 (fault_server, hostile_server, batching_server,
simulated_users, codeform_users), the fixture builders (dataset_fixtures, eval_fixtures,
scenario_fixtures, view_fixtures, parsec_fixtures, parsec_checkout, project_copy), paused_apor.py,
an `apor` entry point stopped at chosen points, and parsec_apor.py, one trusting a stand-in PARSEC
checkout. Importable as `support.<module>` (pyproject.toml puts tests/ on the pytest path; bench
scripts add tests/ to sys.path)."""
