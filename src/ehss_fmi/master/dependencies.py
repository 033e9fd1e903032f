"""Layer 4: direct-feedthrough dependency analysis and algebraic-loop detection.

The graph has an edge ``i -> j`` when a connection drives an input ``u`` of
component ``j`` from an output of ``i`` and some output of ``j`` that itself
drives a connection depends directly on ``u`` (ModelStructure ``dependencies``;
missing information counts as "depends on every input"). Strongly connected
components of that graph with more than one member, or with a self edge, are
algebraic loops. Outputs that drive no connection cannot close a loop: a plant
whose flow output depends on its valve current is not in a loop with its
controller unless that flow is fed back.

An output that is only observed (recorded) but depends directly on a connected
input is read once more after all inputs are written (``reread``), so that
observers see it consistent with the inputs at the same communication point.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from .fmi import FmuDescription
from .system import Connection, VariableRef


@dataclass(frozen=True)
class Group:
    """Components evaluated together in the exchange phase.

    A single component, or an algebraic loop (``loop`` True) whose
    ``variables`` name the connections that close it (``source->target``).
    """

    members: tuple[str, ...]
    loop: bool
    variables: tuple[str, ...] = ()


@dataclass(frozen=True)
class Dependencies:
    """Result of :func:`analyze`: exchange groups in dependency order."""

    groups: tuple[Group, ...]
    feedthrough: Mapping[str, bool]
    reread: Mapping[str, bool]

    @property
    def order(self) -> tuple[str, ...]:
        """All components, sources before the components they feed through to."""
        return tuple(name for g in self.groups for name in g.members)

    @property
    def loops(self) -> tuple[Group, ...]:
        """The algebraic loops."""
        return tuple(g for g in self.groups if g.loop)


def analyze(
    names: Sequence[str],
    connections: Sequence[Connection],
    descriptions: Mapping[str, FmuDescription],
    observed: Iterable[VariableRef] = (),
    actuated: Iterable[VariableRef] = (),
) -> Dependencies:
    """Order ``names`` for the exchange phase and find algebraic loops.

    ``observed`` are variables read for observers (recorded), which need a
    second read when they depend directly on a connected input of a component
    that is not otherwise evaluated after its inputs. ``actuated`` are inputs that
    actions or noise write (connected or not): a component whose connected outputs
    depend on one of them is evaluated after writing its inputs (direct feedthrough).
    """
    edges: dict[str, set[str]] = {n: set() for n in names}
    feeding: list[Connection] = []
    feedthrough = {n: False for n in names}
    driving = {(c.source.component, c.source.name) for c in connections}
    watched = {(ref.component, ref.name) for ref in observed}
    late = {n: False for n in names}
    for conn in connections:
        dst = conn.target
        desc = descriptions[dst.component]
        dependent = [out.name for out in desc.outputs() if desc.depends_on(out.name, dst.name)]
        if any((dst.component, out) in driving for out in dependent):
            edges[conn.source.component].add(dst.component)
            feeding.append(conn)
            feedthrough[dst.component] = True
        elif any((dst.component, out) in watched for out in dependent):
            late[dst.component] = True
    for dst in actuated:
        desc = descriptions[dst.component]
        dependent = [out.name for out in desc.outputs() if desc.depends_on(out.name, dst.name)]
        if any((dst.component, out) in driving for out in dependent):
            feedthrough[dst.component] = True
        elif any((dst.component, out) in watched for out in dependent):
            late[dst.component] = True
    sccs = _strongly_connected(names, edges)
    groups = []
    for scc in _topological(names, sccs, edges):
        members = tuple(n for n in names if n in scc)
        is_loop = len(members) > 1 or members[0] in edges[members[0]]
        variables = tuple(
            f"{c.source}->{c.target}" for c in feeding if c.source.component in scc and c.target.component in scc
        ) if is_loop else ()
        groups.append(Group(members, is_loop, variables))
    reread = {n: late[n] and not feedthrough[n] for n in names}
    return Dependencies(tuple(groups), feedthrough, reread)


def _strongly_connected(names: Sequence[str], edges: Mapping[str, set[str]]) -> list[frozenset[str]]:
    """Tarjan's algorithm (graphs here have a handful of nodes: recursion is fine)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    result: list[frozenset[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v], key=names.index):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            scc = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                scc.add(w)
                if w == v:
                    break
            result.append(frozenset(scc))

    for v in names:
        if v not in index:
            visit(v)
    return result


def _topological(
    names: Sequence[str], sccs: list[frozenset[str]], edges: Mapping[str, set[str]]
) -> list[frozenset[str]]:
    """Kahn's algorithm on the condensation; ties broken by definition order."""
    owner = {n: scc for scc in sccs for n in scc}
    succ: dict[frozenset[str], set[frozenset[str]]] = {s: set() for s in sccs}
    indegree = {s: 0 for s in sccs}
    for v, targets in edges.items():
        for w in targets:
            a, b = owner[v], owner[w]
            if a != b and b not in succ[a]:
                succ[a].add(b)
                indegree[b] += 1
    rank = {s: min(names.index(n) for n in s) for s in sccs}
    ready = sorted((s for s in sccs if indegree[s] == 0), key=rank.__getitem__)
    ordered = []
    while ready:
        s = ready.pop(0)
        ordered.append(s)
        for t in succ[s]:
            indegree[t] -= 1
            if indegree[t] == 0:
                ready.append(t)
        ready.sort(key=rank.__getitem__)
    return ordered
