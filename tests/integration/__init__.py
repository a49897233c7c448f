"""Tests of the real thing: test servers on 127.0.0.1, `apor` subprocesses, the browser, the embedded LLM (`slow`)."""
