"""Read-only attributes declared in one line with their documentation.

:class:`ReadOnly` is the base of the small descriptors that forward an attribute of a class to
where its value lives (a row of a batch's array, a field of a configuration section): the
subclass says how to read the value (:meth:`ReadOnly.read`), the declaration gives its
docstring, ``help()`` and ``inspect.getdoc`` show it, and assigning or deleting the attribute
raises ``AttributeError`` as for a property without a setter.
"""

from __future__ import annotations

from typing import Any, Generic, TypeVar, overload

__all__ = ["ReadOnly"]

_T = TypeVar("_T")


class ReadOnly(Generic[_T]):
    """A documented read-only attribute of the owner class, computed on each access.

    Parameters
    ----------
    doc : str
        The attribute's docstring (``__doc__``).

    Attributes
    ----------
    name : str
        The attribute's name in the owner class (set when the class is created).
    """

    def __init__(self, doc: str) -> None:
        self.__doc__ = doc
        self.name = ""

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    @overload
    def __get__(self, obj: None, owner: type | None = None) -> ReadOnly[_T]: ...

    @overload
    def __get__(self, obj: object, owner: type | None = None) -> _T: ...

    def __get__(self, obj: object | None, owner: type | None = None) -> ReadOnly[_T] | _T:
        return self if obj is None else self.read(obj)

    def __set__(self, obj: object, value: Any) -> None:
        raise AttributeError(f"{type(obj).__name__}.{self.name} is read-only")

    def __delete__(self, obj: object) -> None:
        raise AttributeError(f"{type(obj).__name__}.{self.name} is read-only")

    def read(self, obj: Any) -> _T:
        """The attribute's value for instance ``obj`` (defined by the subclass)."""
        raise NotImplementedError
