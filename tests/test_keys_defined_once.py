"""Each observation, action, target and info key is written as a literal in one module only,
`kstar_rl/keys.py`; the rest of the package imports the names (docstrings and messages aside).
"""

import ast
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


KEY_NAMES = {k for k, v in vars(keys).items() if k.isupper() and isinstance(v, str)}


def nested_key_literals(source: str) -> list[tuple[int, str]]:
    """(line, text) of each string in a nested key that starts with a keys.py name, such as
    ``(OBSERVATION, "graph_nodes")``: a key keys.py does not hold yet."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Tuple) or not node.elts:
            continue
        first = node.elts[0]
        if isinstance(first, ast.Name) and first.id in KEY_NAMES:
            found += [
                (e.lineno, e.value)
                for e in node.elts[1:]
                if isinstance(e, ast.Constant) and isinstance(e.value, str)
            ]
    return found


def test_nested_keys_are_made_of_keys_py_names():
    offenders = [
        f"{path.relative_to(PACKAGE)}:{line}: {text!r}"
        for path in sorted(PACKAGE.rglob("*.py"))
        for line, text in nested_key_literals(path.read_text())
    ]
    assert not offenders, "add these keys to kstar_rl/keys.py:\n" + "\n".join(offenders)
    assert nested_key_literals('K = (OBSERVATION, "graph_nodes")\n') == [(1, "graph_nodes")]
