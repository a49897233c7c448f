"""Following profiles/README.md (adding the profile its minimal example shows) breaks no test
(issue 29 item 5): the tests of the shipped profiles select the paper's ten by id, and run on a
checkout with the example added too (the `checkout` fixture); here, the example itself and the
project copies the other tests make."""

from __future__ import annotations

import yaml

from apor.inputs import load_profiles
from apor.models import Profile
from support.project_copy import PAPER_PROFILE_IDS, copy_project, readme_profile, with_readme_profile


def test_the_readme_example_is_a_valid_profile_named_as_its_file():
    profile_id, text = readme_profile()
    assert Profile.model_validate(yaml.safe_load(text)).id == profile_id not in PAPER_PROFILE_IDS


def test_a_project_copy_holds_the_papers_ten_profiles_when_the_checkout_has_more(tmp_path):
    followed = with_readme_profile(tmp_path / "followed")
    assert len(load_profiles(followed / "profiles")) == len(PAPER_PROFILE_IDS) + 1
    copied = copy_project(tmp_path / "copy", source=followed)
    assert sorted(p.id for p in load_profiles(copied / "profiles")) == sorted(PAPER_PROFILE_IDS)
    assert (copied / "profiles" / "README.md").is_file() and (copied / "profiles" / "profile.schema.json").is_file()
