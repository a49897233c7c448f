"""The one YAML reader of the inputs: strict about duplicate keys, plain YAML otherwise."""

from __future__ import annotations

import pytest

from apor.errors import InputError
from apor.yamlfile import read_yaml


def _read(tmp_path, text: str | bytes):
    path = tmp_path / "input.yaml"
    path.write_bytes(text.encode() if isinstance(text, str) else text)
    return read_yaml(path)


def test_a_key_given_twice_is_named_with_its_line(tmp_path):
    with pytest.raises(InputError) as err:
        _read(tmp_path, "rooms:\n  - room: kitchen\n    min_pieces: 3\n    min_pieces: 9\n")
    assert err.value.field == "min_pieces" and "line 4" in err.value.message


def test_merge_keys_and_equal_keys_in_different_mappings_are_fine(tmp_path):
    text = "base: &b {level: low, kind: top}\nsurfaces:\n  - <<: *b\n    level: high\n  - {level: mid}\n"
    assert _read(tmp_path, text)["surfaces"] == [{"level": "high", "kind": "top"}, {"level": "mid"}]


def test_malformed_yaml_is_one_line_with_its_position(tmp_path):
    with pytest.raises(InputError) as err:
        _read(tmp_path, "rooms: [kitchen\n  - oops: ]")
    assert "\n" not in str(err.value) and "line 2" in str(err.value)


def test_non_utf8_names_the_byte(tmp_path):
    with pytest.raises(InputError, match="0xe9"):
        _read(tmp_path, "name: caf\xe9\n".encode("latin-1"))
