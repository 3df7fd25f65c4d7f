"""Each observation, action, target and info key is written as a literal in one module only,
`kstar_rl/keys.py`; the rest of the package imports the names (docstrings and messages aside).
"""

import io
import tokenize
from pathlib import Path

import kstar_rl
from kstar_rl import keys

PACKAGE = Path(kstar_rl.__file__).parent
KEY_VALUES = {v for k, v in vars(keys).items() if k.isupper() and isinstance(v, str)}


def key_literals(source: str) -> list[tuple[int, str]]:
    """(line, key) of each plain string token equal to a key: not docstrings, not f-strings."""
    found = []
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        text = token.string
        if token.type != tokenize.STRING or text.startswith(('"""', "'''")):
            continue
        if text[0] in "\"'" and text[-1] == text[0] and text[1:-1] in KEY_VALUES:
            found.append((token.start[0], text[1:-1]))
    return found


def test_key_literals_live_in_keys_py_only():
    assert {"joint_pos", "action", "success", "rgb"} <= KEY_VALUES
    offenders = [
        f"{path.relative_to(PACKAGE)}:{line}: {key!r}"
        for path in sorted(PACKAGE.rglob("*.py"))
        if path.name != "keys.py"
        for line, key in key_literals(path.read_text())
    ]
    assert not offenders, "use the names of kstar_rl.keys:\n" + "\n".join(offenders)


def test_the_check_sees_a_literal():
    assert key_literals('x = obs["joint_pos"]\n') == [(1, "joint_pos")]
    assert key_literals('"""a "joint_pos" docstring"""\nf"{1} joint_pos"\n') == []
