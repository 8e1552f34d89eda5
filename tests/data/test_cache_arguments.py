"""Issue 31 #5: `cache build --batch-size -1` exited 0 with an empty cache that later builds reused."""

import pytest

from omega0.cli import main


@pytest.mark.parametrize("value", ["-1", "0", "x"])
def test_a_bad_batch_size_is_refused_at_parse_time(tmp_path, capsys, value):
    with pytest.raises(SystemExit) as exit_:
        main(["cache", "build", "--dataset", str(tmp_path), "--encoder", "t5", "--batch-size", value])
    assert exit_.value.code == 2
    assert "--batch-size" in capsys.readouterr().err.strip().splitlines()[-1]


def test_build_cache_refuses_a_non_positive_batch_size_before_writing(tiny_copy):
    from omega0.training.cache import CacheSpec, build_cache

    spec = CacheSpec.__new__(CacheSpec)
    object.__setattr__(spec, "encoder", "t5")
    with pytest.raises(ValueError, match="batch_size must be an integer >= 1, got -1"):
        build_cache(tiny_copy, spec, batch_size=-1)
    assert not (tiny_copy / "cache").exists()
