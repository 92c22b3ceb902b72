"""atp_warp.config helpers that results rely on."""

import os
from pathlib import Path

from atp_warp.config import ROOT, repo_relative


def test_repo_relative_names_a_repository_file_the_same_on_every_clone(tmp_path, monkeypatch):
    """Results record files by repo_relative: a file of the checkout relative to its root however it was given
    (absolute, relative to another directory, through a link from outside); any other file absolute, whatever
    the working directory (hand checks of each case)."""
    want = "assets/wearer/policy.pt"
    assert repo_relative(ROOT / "assets" / "wearer" / "policy.pt") == want
    monkeypatch.chdir(ROOT / "assets")
    assert repo_relative(Path("wearer") / ".." / "wearer" / "policy.pt") == want
    os.symlink(ROOT / want, tmp_path / "link.pt")
    monkeypatch.chdir(tmp_path)
    assert repo_relative("link.pt") == want
    assert repo_relative(tmp_path / "x.pt") == str(tmp_path.resolve() / "x.pt")
    assert repo_relative("sub/x.pt") == str(tmp_path.resolve() / "sub" / "x.pt")


def test_policy_label_names_the_default_shipped():
    from atp_warp.config import policy_label

    assert policy_label(None) == policy_label("") == "shipped"
    assert policy_label(ROOT / "assets" / "wearer" / "policy.pt") == "assets/wearer/policy.pt"
