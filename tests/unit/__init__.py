"""Pure tests (seconds): no server, no subprocess, no browser; at most temporary files. `make test-unit`."""
