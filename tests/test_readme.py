"""Every fenced ``python`` block of README.md runs as written (on CPU), so the manual cannot rot."""

import os
import re
import shutil

import pytest

README = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")
BLOCKS = re.findall(r"^```python\n(.*?)^```", open(README).read(), re.S | re.M)


def test_the_readme_has_python_blocks():
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_python_block_runs(index, tmp_path, monkeypatch):
    code = BLOCKS[index]
    if "import torch" in code:
        pytest.importorskip("torch")
    for top in set(re.findall(r'"/tmp/([\w.-]+)/', code)):  # the block's own scratch folder starts empty
        shutil.rmtree(os.path.join("/tmp", top), ignore_errors=True)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, f"README.md python block {index + 1}", "exec"), {"__name__": "__readme__"})
