"""Helper processes: jobs shared with the caller, their errors raised in it, nothing left running."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pipeline.io.processes import HelperError, Helpers


def test_jobs_are_shared_and_all_done_on_leaving(tmp_path):
    taken = 0
    with Helpers(1, ("pathlib",), backlog=1) as helpers:
        for k in range(12):
            path = tmp_path / f"f{k}"
            if helpers.offer(Path.write_text, path, str(k)):
                taken += 1
            else:
                path.write_text(str(k))
    assert sorted(int(p.read_text()) for p in tmp_path.iterdir()) == list(range(12))
    assert 1 <= taken <= 12  # the first offer always finds room


def test_a_jobs_error_is_raised_in_the_caller():
    with pytest.raises(ValueError, match="invalid literal for int"):
        with Helpers(1) as helpers:
            assert helpers.offer(int, "x")


def test_a_helper_that_dies_is_a_one_line_error():
    with pytest.raises(HelperError, match="a helper process died before finishing its jobs"):
        with Helpers(1) as helpers:
            assert helpers.offer(os._exit, 3)


def test_no_helpers_declines_every_offer():
    with Helpers(0) as helpers:
        assert not helpers.offer(int, "1")
