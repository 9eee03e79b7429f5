"""sgn.malloc: the sgn command keeps freed memory on glibc, and SGN_CPU_MALLOC=system opts out."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

CHECK = "from sgn.malloc import keep_freed_memory; print(keep_freed_memory())"


def run(env_value: str | None) -> str:
    env = dict(os.environ)
    env.pop("SGN_CPU_MALLOC", None)
    if env_value is not None:
        env["SGN_CPU_MALLOC"] = env_value
    return subprocess.run([sys.executable, "-c", CHECK], env=env, capture_output=True, text=True,
                          check=True).stdout.strip()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt: Linux only")
def test_keep_freed_memory_applies_on_glibc_and_opts_out_with_the_env_variable():
    import platform

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("not glibc")
    assert run(None) == "True"
    assert run("system") == "False"
