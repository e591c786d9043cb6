"""The one YAML reader for configuration, scenarios and robots: safe and bounded.

PyYAML's ``SafeLoader`` builds no objects but still trusts the document's shape: a
repeated key silently replaces the first (two ``escort:`` blocks drop the first one's
settings), an alias bomb (``a: &a [*b, *b, ...]``) expands exponentially, thousands of
nesting levels overflow Python's stack and a million keys take minutes to validate.
:class:`StrictLoader` refuses each of those while the document is composed, so a hostile
or mangled file ends in one line naming the file, the place and the limit, in
milliseconds:

- a duplicate key, naming the line of both;
- any alias (``*name``) -- configuration is short, and an alias is the bomb's only tool;
- more than :data:`MAX_DEPTH` levels of nesting or :data:`MAX_NODES` values in all;
- a file larger than :data:`MAX_FILE_BYTES` (checked before it is parsed).

Floats are read as YAML 1.2 writes them, so ``1e-3`` is a number, not the string
PyYAML's YAML 1.1 rules make of it.
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any

import yaml
from yaml.composer import Composer
from yaml.constructor import ConstructorError, SafeConstructor
from yaml.nodes import MappingNode, Node
from yaml.resolver import Resolver

if TYPE_CHECKING:
    _LoaderBase = yaml.SafeLoader  # what the mixin's methods may call
else:
    _LoaderBase = object

# The shipped files are under 5 KB, 180 values and 6 levels deep; these leave a wide
# margin for real venues and scenarios while keeping a hostile file's cost in
# milliseconds (docs/hardening.md has the figures).
MAX_FILE_BYTES = 128 * 1024
MAX_DEPTH = 32
MAX_NODES = 5_000


class YamlLimitError(yaml.YAMLError):
    """The document breaks one of this module's rules; ``str()`` is one line."""

    def __init__(self, problem: str, mark: yaml.Mark | None = None) -> None:
        self.problem = problem
        self.problem_mark = mark
        super().__init__(problem)

    def __str__(self) -> str:
        if self.problem_mark is None or " line " in self.problem:
            return self.problem
        return f"{self.problem} (line {self.problem_mark.line + 1})"


# YAML 1.2 floats with an exponent (1e3, 1.5e-3): YAML 1.1, which PyYAML follows, wants a
# dot and a signed exponent, and reads the rest as strings. Tried after 1.1's own rules.
_FLOAT_EXP = re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$")


class _Strict(_LoaderBase):
    """The rules, over either event source: refuse duplicate keys and aliases, bound
    depth and count. Composing and constructing stay PyYAML's Python classes."""

    _depth = 0
    _nodes = 0

    def compose_node(self, parent: Node | None, index: Any) -> Node:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise YamlLimitError(
                f"aliases (*{event.anchor}) are not allowed in configuration: write the value out",
                event.start_mark,
            )
        self._nodes += 1
        if self._nodes > MAX_NODES:
            raise YamlLimitError(
                f"more than {MAX_NODES} values: not a configuration file",
                self.peek_event().start_mark,
            )
        self._depth += 1
        try:
            if self._depth > MAX_DEPTH:
                raise YamlLimitError(
                    f"nested more than {MAX_DEPTH} levels deep", self.peek_event().start_mark
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_mapping(self, node: MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, str] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                raise YamlLimitError(
                    "merge keys (<<) are not allowed in configuration: write the keys out",
                    key_node.start_mark,
                )
            key = self.construct_object(key_node, deep=True)
            try:
                first = seen.get(key)
            except TypeError:
                raise ConstructorError(
                    None, None, "a key must be a plain value", key_node.start_mark
                ) from None
            mark = key_node.start_mark
            where = f"line {mark.line + 1}, column {mark.column + 1}"
            if first is not None:
                raise YamlLimitError(
                    f"duplicate key {key!r} at {where} (first at {first}): "
                    "the second would silently replace the first",
                    mark,
                )
            seen[key] = where
        return super().construct_mapping(node, deep=deep)


class PureStrictLoader(_Strict, yaml.SafeLoader):
    """:class:`_Strict` over PyYAML's pure-Python scanner and parser."""


try:
    from yaml.cyaml import CParser  # type: ignore[attr-defined]  # not re-exported
except ImportError:  # PyYAML built without libyaml
    StrictLoader: type[yaml.SafeLoader] = PureStrictLoader
else:

    class FastStrictLoader(_Strict, Composer, CParser, SafeConstructor, Resolver):
        """:class:`_Strict` over libyaml's scanner and parser: 6x faster on a 10 000-key
        file, and libyaml has no quadratic scan of deep flow nesting. Composer comes
        before CParser so that the Python composer, with the rules, is the one used."""

        def __init__(self, stream: Any) -> None:
            CParser.__init__(self, stream)
            Composer.__init__(self)
            SafeConstructor.__init__(self)
            Resolver.__init__(self)

    StrictLoader = FastStrictLoader


# add_implicit_resolver copies the parent's table first: yaml.SafeLoader is unchanged.
PureStrictLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_EXP, list("-+.0123456789"))
if StrictLoader is not PureStrictLoader:
    StrictLoader.add_implicit_resolver("tag:yaml.org,2002:float", _FLOAT_EXP, list("-+.0123456789"))


def load_yaml_text(text: str) -> Any:
    """Parse one YAML document under :class:`StrictLoader` (raises ``yaml.YAMLError``)."""
    if len(text.encode("utf-8", errors="surrogatepass")) > MAX_FILE_BYTES:
        raise YamlLimitError(f"larger than {MAX_FILE_BYTES // 1024} KiB: not a configuration file")
    loader = StrictLoader(text)
    try:
        return loader.get_single_data()
    finally:
        loader.dispose()
