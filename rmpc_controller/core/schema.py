"""One parameter schema for every configuration: :class:`Param`, :class:`Config`, errors.

A configuration is a frozen dataclass deriving from :class:`Config` whose fields are made by
:func:`param` (default, meaning, allowed values: one line per parameter). Construction
checks every field against its :class:`Param` and raises :class:`ConfigError` naming the
parameter, its value and the allowed values; ``from_dict`` rejects unknown keys. The ROS
nodes declare their parameters from the same schema (``rmpc_controller.ros.params``), and
the parameter tables of docs/parameters.md are generated from it
(``rmpc_controller.tools.param_table``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import functools
import math
import numbers
from typing import Any, ClassVar, Mapping, TypeVar

__all__ = ['Config', 'ConfigError', 'Param', 'autostart_param', 'enable_odom_tf_param', 'param',
           'schema_of', 'tf_frame_prefix_enable_param', 'tf_frame_prefix_param']


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or outside its range."""


def _g(x: float | None, missing: str) -> str:
    return missing if x is None else f'{x:g}'


@dataclass(frozen=True)
class Param:
    """Type, default, allowed values and meaning of one parameter.

    The type is that of ``default``: ``bool``, ``int``, ``float``, ``str`` or a tuple (a list
    parameter; its items have the type of the default's first item, ``float`` or ``str``).

    Parameters
    ----------
    default : bool, int, float, str or tuple
        Default value.
    doc : str
        One-line meaning, with the unit in brackets.
    lo, hi : float, optional
        Bounds of a number (of each item of a float list); ``None`` = unbounded.
    lo_open : bool
        ``lo`` itself is not allowed.
    choices : tuple, optional
        The allowed values (str or int parameters).
    length : int, optional
        Required length of a list parameter.
    nonempty : bool
        A string (a list) may not be empty.
    """

    default: Any
    doc: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[Any, ...] | None = None
    length: int | None = None
    nonempty: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.default, list):
            object.__setattr__(self, 'default', tuple(self.default))
        if isinstance(self.default, tuple) and not self.default:
            raise TypeError('a list parameter needs a non-empty default (it gives the item type)')
        self.check('default', self.default)

    @property
    def kind(self) -> type:
        """Python type of the value: bool, int, float, str or tuple."""
        return type(self.default)

    @property
    def item_kind(self) -> type | None:
        """Type of the items of a list parameter (float or str), else None."""
        if self.kind is not tuple:
            return None
        return str if isinstance(self.default[0], str) else float

    def describe(self) -> str:
        """Describe the allowed values (for error messages, descriptors and docs/parameters.md)."""
        if self.choices is not None:
            return 'one of ' + ', '.join(repr(c) for c in self.choices)
        kind = self.kind
        if kind is bool:
            return 'true or false'
        if kind is str:
            return 'a non-empty string' if self.nonempty else 'a string'
        if kind is tuple:
            n = '' if self.length is None else f'{self.length} '
            if self.item_kind is str:
                return f'a{" non-empty" if self.nonempty else ""} list of {n}strings'
            return f'a list of {n}finite numbers{self._interval(" in ")}'
        what = 'an integer' if kind is int else 'a finite number'
        return what + (self._interval(' in ') or ' in [-inf, inf]')

    def _interval(self, prefix: str) -> str:
        if self.lo is None and self.hi is None:
            return ''
        left = '(' if self.lo_open else '['
        return f'{prefix}{left}{_g(self.lo, "-inf")}, {_g(self.hi, "inf")}]'

    def in_range(self, x: float) -> bool:
        """Whether the number ``x`` is finite and within ``lo`` and ``hi``."""
        if not math.isfinite(x):
            return False
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        return self.hi is None or x <= self.hi

    def check(self, name: str, value: Any) -> Any:
        """Return ``value`` converted to the parameter's type, or raise :class:`ConfigError`.

        ints become floats for a float parameter, integral floats ints for an int one, lists
        tuples.
        """
        bad = ConfigError(f'{name} (={value!r}) must be {self.describe()}')
        kind = self.kind
        if kind is bool or kind is str:
            if not isinstance(value, kind) or (self.nonempty and not value):
                raise bad
        elif kind is tuple:
            value = self._check_list(value, bad)
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise bad
            if kind is int:
                if not math.isfinite(value) or float(value) != int(value):
                    raise bad
                value = int(value)
            else:
                value = float(value)
            if self.choices is None and not self.in_range(value):
                raise bad
        if self.choices is not None and value not in self.choices:
            raise bad
        return value

    def _check_list(self, value: Any, bad: ConfigError) -> tuple:
        if isinstance(value, (str, bytes)):
            raise bad
        try:
            items = tuple(value)
        except TypeError:
            raise bad from None
        if self.length is not None and len(items) != self.length:
            raise bad
        if self.nonempty and not items:
            raise bad
        if self.item_kind is str:
            if not all(isinstance(x, str) for x in items):
                raise bad
            return items
        if not all(isinstance(x, numbers.Real) and not isinstance(x, bool) for x in items):
            raise bad
        items = tuple(float(x) for x in items)
        if not all(self.in_range(x) for x in items):
            raise bad
        return items


def param(default: Any, doc: str, **kwargs: Any) -> Any:
    """Dataclass field of a :class:`Config` with its :class:`Param` (arguments as Param's)."""
    p = Param(default, doc, **kwargs)
    return dataclasses.field(default=p.default, metadata={'param': p})


def tf_frame_prefix_enable_param() -> Any:
    """``tf_frame_prefix_enable``, as diff_drive_controller's (one definition for every node)."""
    return param(True, 'prefix the frame ids (odometry, TF, frame checks) with '
                 '`tf_frame_prefix`')


def tf_frame_prefix_param() -> Any:
    """``tf_frame_prefix``, as diff_drive_controller's."""
    return param('', "prefix of the frame ids; empty: the node's namespace (under /rob1 "
                 "'odom' is 'rob1/odom')")


def enable_odom_tf_param() -> Any:
    """``enable_odom_tf``, as diff_drive_controller's."""
    return param(True, 'publish odom -> base_link on /tf (tf2_msgs/TFMessage); off where '
                 'robot_localization publishes it')


def autostart_param() -> Any:
    """``autostart`` of a managed node, as Nav2's lifecycle manager's."""
    return param(True, 'configure and activate the managed node at start (else through '
                 '~/change_state)')


C = TypeVar('C', bound='Config')


def schema_of(cls: type[Config] | Config) -> dict[str, Param]:
    """Name -> :class:`Param` of every field of a :class:`Config` dataclass, in order.

    Raises TypeError for a field that is not a :func:`param` or whose annotation is not the
    type of its default (``x: float = param(1, ...)`` would make an int parameter).
    """
    if not isinstance(cls, type):
        cls = type(cls)
    return dict(_schema(cls))


@functools.cache
def _schema(cls: type) -> tuple[tuple[str, Param], ...]:
    out = []
    for f in dataclasses.fields(cls):
        p = f.metadata.get('param')
        if p is None:
            raise TypeError(f'{cls.__name__}.{f.name} must be a param(...) field')
        ann = f.type if isinstance(f.type, str) else getattr(
            getattr(f.type, '__origin__', f.type), '__name__', str(f.type))
        if ann.split('[')[0] != p.kind.__name__:
            raise TypeError(f'{cls.__name__}.{f.name}: annotation {ann} but default '
                            f'{p.default!r} is a {p.kind.__name__}')
        out.append((f.name, p))
    return tuple(out)


class Config:
    """Base of the frozen configuration dataclasses whose fields are :func:`param` fields.

    Construction converts and checks every field (:meth:`Param.check`); a subclass adds its
    cross-field checks in ``__post_init__`` after calling ``super().__post_init__()``.
    ``KIND`` names the configuration in the message about unknown keys.
    """

    KIND: ClassVar[str] = ''

    def __post_init__(self) -> None:
        for name, p in schema_of(self).items():
            object.__setattr__(self, name, p.check(name, getattr(self, name)))

    @classmethod
    def schema(cls) -> dict[str, Param]:
        """Name -> :class:`Param` of every parameter."""
        return schema_of(cls)

    @classmethod
    def from_dict(cls: type[C], data: Mapping[str, Any], base: C | None = None) -> C:
        """Build from a mapping (over ``base`` if given); unknown keys raise ConfigError."""
        known = cls.schema()
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ConfigError(f'unknown {cls.KIND} parameter(s) {unknown}; '
                              f'allowed: {sorted(known)}')
        if base is not None:
            return dataclasses.replace(base, **dict(data))
        return cls(**dict(data))

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all fields."""
        return {name: getattr(self, name) for name in schema_of(self)}
