"""The real embedded server: llama.cpp's server (xllamacpp) running Gemma 3 270M (a handful of requests)."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import httpx2
import pytest
from support.fault_server import keyed_enum_schema

from apor.config import LLMSettings
from apor.llm import (
    ChatRequest,
    EmbeddedServer,
    EmbeddedServerError,
    LLMClient,
    RemoteEndpoint,
    ResponseCache,
    schema_errors,
)
from apor.llm.embedded import EMBEDDED_MODELS, ENGINE, EmbeddedModel

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600), pytest.mark.usefixtures("embedded_engine")]

SURFACES = ["counter_a.top", "shelf_b.shelf_1", "UNPLACED"]
SCHEMA = keyed_enum_schema(["coffee_mug", "cutting_board", "spatula"], SURFACES)
MESSAGES = [
    {"role": "system", "content": "You are a tidy person who keeps kitchen tools near the counter."},
    {
        "role": "user",
        "content": "Surfaces: counter_a.top, shelf_b.shelf_1, or UNPLACED (leave it out).\n"
        "Objects: coffee_mug, cutting_board, spatula.\nGive each object one surface as JSON.",
    },
]


def request(seed: int) -> ChatRequest:
    return ChatRequest(messages=MESSAGES, schema=SCHEMA, seed=seed, temperature=0.7, top_p=0.95, max_tokens=96)


def gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:  # a zombie is gone for our purpose (it holds no memory, no port)
        return Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1].startswith("Z")
    except (FileNotFoundError, IndexError):
        return True


def wait_gone(pid: int, timeout_s: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if gone(pid):
            return True
        time.sleep(0.1)
    return gone(pid)


def children_of(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(") ", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def test_gemma_answers_validate_repeat_with_the_seed_and_the_server_stops(tmp_path, monkeypatch):
    settings = LLMSettings()
    server = EmbeddedServer.from_settings(settings)

    async def main():
        with ResponseCache(tmp_path / "a.sqlite") as cache:
            async with LLMClient(settings, cache, server) as client:
                report = await client.ready()
                first = await client.complete(request(7))
                other = await client.complete(request(8))
                pids = [p.pid for p in server.processes]
                # The same request again, to the same server, through a second client and cache
                # (a remote endpoint to it, as `apor llm serve` tells its users: with its key).
                monkeypatch.setenv("APOR_LLM_API_KEY", server.api_key)
                remote = LLMSettings(base_urls=server.base_urls, model=server.model, dialect="json_schema")
                with ResponseCache(tmp_path / "b.sqlite") as cache_b:
                    async with LLMClient(remote, cache_b, RemoteEndpoint(remote)) as again_client:
                        again = await again_client.complete(request(7))
                return report, first, other, again, pids

    report, first, other, again, pids = asyncio.run(main())
    assert report.urls[0].dialect == "json_schema"
    assert [o.outcome for o in report.urls[0].outcomes][:1] == ["ok"]
    for result in (first, other):
        assert not result.cached and not result.truncated
        assert schema_errors(result.parsed_json(), SCHEMA) == []
        assert (result.model, result.dialect) == (f"gemma-3-270m-q4_k_m+{ENGINE}", "json_schema")
        assert result.served_model == result.model  # the server names the model asked for: provenance unchanged
    assert again.request_hash == first.request_hash and not again.cached
    assert again.content == first.content  # same seed, same answer
    assert all(wait_gone(pid) for pid in pids), "the embedded server outlived its client"
    assert server.processes == [] and server.startup_s is not None


def test_the_server_dies_with_a_killed_pipeline():
    """SIGKILL leaves the pipeline no chance to clean up: PR_SET_PDEATHSIG stops the server."""
    script = textwrap.dedent(
        """
        import asyncio, time
        from apor.config import LLMSettings
        from apor.llm import EmbeddedServer
        server = EmbeddedServer.from_settings(LLMSettings(), instances=2)
        asyncio.run(server.start())
        print(*(p.pid for p in server.processes), flush=True)
        time.sleep(600)
        """
    )
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        line = parent.stdout.readline()
        server_pids = [int(pid) for pid in line.split()]
        assert len(server_pids) == 2, f"the server did not start: {line!r}"
        assert not any(gone(pid) for pid in server_pids)
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=30)
        assert all(wait_gone(pid) for pid in server_pids), "orphan embedded server left running"
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait()


def test_ctrl_c_during_a_run_stops_the_server():
    script = textwrap.dedent(
        """
        import asyncio
        from apor.config import LLMSettings
        from apor.llm import LLMClient, endpoint_for

        async def main():
            settings = LLMSettings(dialect="json_object")
            async with LLMClient(settings, None, endpoint_for(settings)) as client:
                await client.ready()
                print(*(p.pid for p in client.endpoint.processes), flush=True)
                await asyncio.sleep(600)

        asyncio.run(main())
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        server_pids = [int(pid) for pid in line.split()]
        assert server_pids, f"the server did not start: {line!r}"
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        assert "KeyboardInterrupt" in err
        assert all(wait_gone(pid) for pid in server_pids), "the embedded server survived Ctrl-C"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_serve_forever_serves_until_ctrl_c():
    script = "from apor.config import LLMSettings\nfrom apor.llm import serve_forever\nserve_forever(LLMSettings())\n"
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith(f"Serving gemma-3-270m-q4_k_m+{ENGINE}"), (
            line + proc.stderr.read() if proc.poll() is not None else line
        )
        urls = line.rsplit(" at ", 1)[1].strip().split(",")
        proc.stdout.readline()  # Started in ...
        usage = proc.stdout.readline().split()
        key = next(word.split("=", 1)[1] for word in usage if word.startswith("APOR_LLM_API_KEY="))
        assert httpx2.get(f"{urls[-1]}/models", timeout=30).status_code == 401  # the key is needed
        listed = httpx2.get(f"{urls[-1]}/models", headers={"Authorization": f"Bearer {key}"}, timeout=30).json()
        assert [m["id"] for m in listed["data"]] == [f"gemma-3-270m-q4_k_m+{ENGINE}"]
        server_pids = children_of(proc.pid)  # each instance is a child of the pipeline, none of a launcher
        assert len(server_pids) == len(urls)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
        assert proc.returncode == 0 and "Stopping the server." in out
        assert all(wait_gone(pid) for pid in server_pids)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_port_taken_between_probe_and_bind_is_probed_again(monkeypatch):
    """Another process binds the first instance's probed port first: that instance exits, the
    server sees the port taken (not in the log, which the other instance shares and fills) and
    starts both again on fresh ports."""
    import apor.llm.embedded as embedded

    thief = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    thief.bind(("127.0.0.1", 0))
    thief.listen()
    probed, real_free_ports = [], embedded._free_ports

    def free_ports(host: str, n: int) -> list[int]:
        ports = real_free_ports(host, n)
        if not probed:
            ports[0] = thief.getsockname()[1]
        probed.append(ports)
        return ports

    monkeypatch.setattr(embedded, "_free_ports", free_ports)
    monkeypatch.setattr(EmbeddedServer, "log_tail", lambda self, lines=25: "nothing about ports")
    server = EmbeddedServer(EMBEDDED_MODELS["gemma3-270m"], instances=2)
    try:
        asyncio.run(server.start())
        assert len(probed) == 2 and server.ports == probed[1] != probed[0] and server.running
    finally:
        server.stop()
        thief.close()


def test_a_server_that_cannot_load_its_model_fails_with_its_output(tmp_path):
    bogus = tmp_path / "not-a-model.gguf"
    bogus.write_bytes(b"this is not a GGUF file")
    server = EmbeddedServer(EmbeddedModel("bogus", "bogus-model", "gemma", 2048, "none", lambda: bogus))
    with pytest.raises(EmbeddedServerError) as info:
        asyncio.run(server.start())
    message = str(info.value)
    assert "exited with code" in message and "before it was ready" in message
    assert str(bogus) in message or "gguf" in message.lower()  # the tail of the server's own output
    assert server.processes == []


def test_the_instances_answer_only_their_client_not_a_page_in_the_browser(tmp_path, monkeypatch):
    """Any web page can send requests to 127.0.0.1. Without the key made at start (which is in
    no process's command line) an instance answers 401 to everything, its model list included,
    before it reads a body, however large;
    and ggml's GGML_* settings of the user's environment, which change the arithmetic, do not
    reach it."""
    monkeypatch.setenv("GGML_CPU_TILED_MM_FORCE", "1")
    server = EmbeddedServer(EMBEDDED_MODELS["gemma3-270m"], instances=1)
    try:
        asyncio.run(server.start())
        url, key = server.base_urls[0], server.api_key
        body = {"model": server.model, "messages": MESSAGES, "max_tokens": 4, "seed": 1}
        page = {"Origin": "http://attacker.example", "Content-Type": "text/plain"}
        for headers in (page, {**page, "Authorization": "Bearer guessed"}):
            for method, path, payload in (("POST", "/chat/completions", body), ("GET", "/models", None)):
                response = httpx2.request(method, url + path, json=payload, headers=headers, timeout=60, trust_env=False)
                assert response.status_code == 401, (headers, path, response.text)
        # A 400 MB body from a page, under a foreign Host: refused before it is read.
        with socket.create_connection((server.host, server.ports[0]), timeout=10) as page_socket:
            page_socket.sendall(
                b"POST /v1/chat/completions HTTP/1.1\r\nHost: attacker.example\r\nOrigin: http://attacker.example\r\n"
                b"Content-Type: text/plain\r\nContent-Length: 419430400\r\n\r\n"
            )
            sent = 0
            try:
                while sent < 419430400:
                    page_socket.sendall(b"x" * 2**20)
                    sent += 2**20
            except OSError:  # the server closed the connection
                pass
            assert sent < 64 * 2**20 and page_socket.recv(64).startswith(b"HTTP/1.1 401")
        answered = httpx2.post(f"{url}/chat/completions", json=body, headers=server.auth_headers(), timeout=120,
                               trust_env=False)  # fmt: skip
        assert answered.status_code == 200, answered.text
        pid = server.processes[0].pid
        assert len(key) >= 40 and key not in Path(f"/proc/{pid}/cmdline").read_text()
        assert "GGML_CPU_TILED_MM_FORCE" not in Path(f"/proc/{pid}/environ").read_bytes().decode()
    finally:
        server.stop()
    assert server.api_key == ""  # a restart makes another


def test_answers_do_not_depend_on_the_instance_or_on_what_it_answered_before(tmp_path):
    """The same requests, one instance one at a time, then two instances in the reverse order:
    the very same answers, so two runs are byte-identical whatever their timing. (Not so with
    one server decoding several requests together, or reusing a cached prompt prefix: the
    logits move in their last bits and a few sampled answers change.)"""
    seeds = list(range(11, 19))

    async def answers(order: list[int], instances: int) -> dict[int, str]:
        settings = LLMSettings(dialect="json_schema")
        server = EmbeddedServer.from_settings(settings, instances=instances)
        with ResponseCache(tmp_path / f"{instances}.sqlite") as cache:
            async with LLMClient(settings, cache, server) as client:

                async def one(seed: int) -> tuple[int, str]:
                    return seed, (await client.complete(request(seed))).content

                return dict(await asyncio.gather(*(one(s) for s in order)))

    alone = asyncio.run(answers(seeds, 1))
    spread = asyncio.run(answers(seeds[::-1], 2))
    assert spread == alone
    assert len(set(alone.values())) > 1  # the seeds do change the answers: the comparison can fail


def test_sigterm_while_an_instance_loads_exits_143_and_leaves_no_instance():
    """`apor llm serve` is sent SIGTERM as soon as its instance exists, while it loads the model
    (the pipeline waiting for it to answer): 143, the shell's code for SIGTERM, and no instance left."""
    env = dict(os.environ, APOR_LLM_SERVERS="1")
    proc = subprocess.Popen([sys.executable, "-m", "apor", "llm", "serve"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not (instances := children_of(proc.pid)) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert instances, f"no instance was started: {proc.poll()}"
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 143 and "Traceback" not in err, err[-3000:]
        assert all(wait_gone(pid) for pid in instances), "an instance outlived `apor llm serve`"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
