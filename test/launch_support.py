"""What the launch tests share outside fixtures: the package's console scripts as setup.py declares them."""
import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def console_scripts() -> dict[str, str]:
    """setup.py's console_scripts: name -> 'module:function'."""
    tree = ast.parse((REPO / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return dict(entry.replace(' ', '').split('=') for entry in ast.literal_eval(value))
    raise AssertionError('setup.py has no console_scripts')
