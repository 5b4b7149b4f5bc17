"""Search for a cheaper equivalent program: polynomial reduction modulo declared
constraints, then kernel extraction across all outputs.

The stage works on a traced operation whatever its spelling. Every value is turned
into a polynomial over *leaves*: inputs, values kept materialized, and opaque terms
(divisions, square roots, trig, selections, floats), which are never looked into.

0. **Normalized vectors.** Each vector the program divides by its own norm
   (``e_j / sqrt(sum e_k^2)``, however ``e`` is written) has its components bound
   as values (:func:`materialize_normalized`), as ``algebra.let`` binds the
   catalogue's normalized operators: ``e_j / |e|`` is then one unit leaf, instead of
   a quotient sympy folds into every product that uses it.
1. **Inlining.** A materialized value (``algebra.let``: every Hamilton product is one)
   is expanded into its consumer while the expansion stays under :data:`TERMS`
   terms; beyond that it stays a leaf, so a chain stays linear in size. A unit run
   (below) that a consumer uses quadratically is never inlined: the product of a
   chain of unit quaternions is reduced as the unit quaternion it is.
2. **Facts.** A group of leaves is *unit* (the sum of their squares is 1) when it is
   declared so (:class:`Unit`, :func:`unit`), when it was normalized by the program
   (each ``e_j`` times ``1/|e|`` is a unit leaf), or when a run of 3 or 4
   consecutive bound values is unit on every sample of valid inputs (a product of
   unit quaternions, say).
3. **Reduction.** Each polynomial is reduced modulo every unit group by rewriting
   the square of one chosen member ``w_i^2 -> 1 - sum_{k != i} w_k^2`` (a Groebner
   basis: the leading squares of disjoint groups are coprime, so the normal form
   is unique). Which member is eliminated is a choice the search tries.
4. **Kernel extraction** (after Hosangadi, Fallah and Kastner, IEEE TCAD 2006):
   greedily, the two-term kernel ``k1 + r k2`` with the largest estimated saving,
   counted over every co-kernel ``g`` with ``g (c k1 + c r k2)`` in any polynomial
   and matched up to a signed scale ``c``, becomes a new value; repeated (kernels
   of kernels build longer ones) within :data:`STEPS` steps. A kernel met once
   with a co-kernel is a factorization. Incremental: a step re-pairs only the terms
   it changed, so its cost does not grow with the program.

The candidates: the normalized vectors' components expanded like any value (those
whose expansion passes :data:`TERMS` kept as written) or all kept as written
(opaque: the program's own nesting, ``a'' x n``, is cheaper than any sum of
products over the inputs); each with reduction off or eliminating member 0..3,
then extracted; candidates with the same polynomials are tried once. Each is
lowered, optimized and counted under the paper's convention; the cheapest that
agrees with the original kernel on random valid inputs (unit where declared,
deliberately off the unit sphere elsewhere) is kept, else the operation as written.
Deterministic: every order is that of the trace or of sorted integer keys, and
budgets count terms and steps, never time.

    rewrite(op, constraints) -> Rewritten(op, before, after, form, kernel)
    search(op) -> op, or its cheaper equivalent under op.unit (the build's stage)
    rewrite_traced(op, constraints) -> Traced
    unit(op, *ports) -> tuple[Unit, ...]
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

import numpy as np
import sympy as sp

from spatialgen.algebra import let
from spatialgen.cost import PAPER, Counts
from spatialgen.evaluate import evaluate
from spatialgen.ir import Kernel
from spatialgen.lower import lower
from spatialgen.optimize import optimize
from spatialgen.reassociate import reassociate
from spatialgen.samples import sample_inputs
from spatialgen.spec import EPSILON, PRECISIONS, Operation, SpecError, Traced

TERMS = 40
"""Largest expansion (terms) that an inlined value may produce in its consumer."""
STEPS = 4000
"""Most kernel extractions per candidate program."""
SAMPLES = 48
"""Random valid inputs on which facts are detected and rewrites verified."""
TOLERANCE = 1e-9

Mono = tuple[tuple[int, int], ...]  # (leaf id, exponent) by increasing id
Coef = int | Fraction  # int while the denominator is 1: int arithmetic is far faster
Poly = dict[Mono, Coef]


@dataclass(frozen=True)
class Unit:
    """A declared fact: the squares of elements ``indices`` of input ``port`` sum to 1."""

    port: str
    indices: tuple[int, ...]


def unit(op: Operation, *ports: str) -> tuple[Unit, ...]:
    """``ports`` of ``op`` hold unit quaternions (Quat, the q of a QV) or unit vectors
    (Vec3); an HT's o and a are each a unit vector (their orthogonality is not used)."""
    layouts = {p.name: p.layout for p in op.inputs}
    facts: list[Unit] = []
    for name in ports:
        kind, size = layouts[name].kind, layouts[name].size
        if kind in ("quat", "qv"):
            facts.append(Unit(name, (0, 1, 2, 3)))
        elif kind == "ht":
            facts += [Unit(name, (0, 1, 2)), Unit(name, (3, 4, 5))]
        elif size == 3:
            facts.append(Unit(name, (0, 1, 2)))
        else:
            raise ValueError(f"{op.name}: input {name!r} ({layouts[name]}) has no unit form")
    return tuple(facts)


class _TooBig(Exception):
    """An expansion passed the term budget."""


# ---- polynomials over leaf ids ----------------------------------------------------------------


def _coef(num: int, den: int) -> Coef:
    return num if den == 1 else Fraction(num, den)


def _mono_mul(a: Mono, b: Mono) -> Mono:
    exps = dict(a)
    for v, e in b:
        exps[v] = exps.get(v, 0) + e
    return tuple(sorted(exps.items()))


def _mono_div(a: Mono, g: Mono) -> Mono:
    exps = dict(a)
    for v, e in g:
        exps[v] -= e
    return tuple((v, e) for v, e in sorted(exps.items()) if e)


def _mono_gcd(a: Mono, b: Mono) -> Mono:
    eb = dict(b)
    return tuple((v, min(e, eb[v])) for v, e in a if v in eb)


def _degree(m: Mono) -> int:
    return sum(e for _, e in m)


def _add_into(acc: Poly, p: Poly, scale: Coef = 1) -> None:
    for m, c in p.items():
        s = acc.get(m, 0) + c * scale
        if s:
            acc[m] = s
        else:
            acc.pop(m, None)


def _mul(a: Poly, b: Poly, cap: int) -> Poly:
    out: Poly = {}
    for (ma, ca), (mb, cb) in itertools.product(a.items(), b.items()):
        _add_into(out, {_mono_mul(ma, mb): ca * cb})
    if len(out) > cap:
        raise _TooBig
    return out


def _sorted(p: Poly) -> Poly:
    return dict(sorted(p.items()))


# ---- the program as polynomials ---------------------------------------------------------------


@dataclass
class _Leaf:
    """A leaf: an input or a materialized binding (``symbol``), an opaque expression
    (``expr``), a normalized member (``unit_of``: (member symbol, 1/sqrt(S) leaf))
    or an extracted kernel (``poly``)."""

    symbol: sp.Symbol | None = None
    expr: sp.Expr | None = None
    unit_of: tuple[int, int] | None = None
    poly: Poly | None = None


def _unit_factor(e: sp.Expr) -> tuple[tuple[sp.Symbol, ...], int] | None:
    """``S**(-k/2)`` with ``S`` a sum of squares of symbols: (those symbols, k)."""
    if not (isinstance(e, sp.Pow) and e.exp.is_Rational and e.exp < 0 and e.exp.q in (1, 2)):
        return None
    base = e.base
    if not isinstance(base, sp.Add):
        return None
    syms = []
    for t in base.args:
        if not (isinstance(t, sp.Pow) and t.exp == 2 and isinstance(t.base, sp.Symbol)):
            return None
        syms.append(t.base)
    k = -e.exp * 2
    return tuple(sorted(syms, key=sp.default_sort_key)), int(k)


@dataclass
class _Program:
    """The traced operation over leaves, for one inlining budget."""

    traced: Traced
    keep: frozenset[sp.Symbol] = frozenset()  # bindings never inlined (unit values)
    written: frozenset[sp.Symbol] = frozenset()  # bindings kept as written, opaque
    leaves: list[_Leaf] = field(default_factory=list)
    ids: dict[Any, int] = field(default_factory=dict)  # symbol / expr / ("unit", ...) -> id
    groups: list[tuple[int, ...]] = field(default_factory=list)  # unit groups of leaf ids
    bound: dict[sp.Symbol, Poly] = field(default_factory=dict)  # binding -> its polynomial
    order: dict[sp.Symbol, int] = field(default_factory=dict)  # binding -> trace position
    materialized: list[sp.Symbol] = field(default_factory=list)
    outputs: list[Poly] = field(default_factory=list)

    def leaf(self, key: Any, make: Callable[[], _Leaf]) -> Poly:
        if key not in self.ids:
            self.ids[key] = len(self.leaves)
            self.leaves.append(make())
        return {((self.ids[key], 1),): 1}

    def symbol(self, s: sp.Symbol) -> Poly:
        if s in self.order and s not in self.materialized:
            self.materialized.append(s)
        return self.leaf(s, lambda: _Leaf(symbol=s))

    def build(self) -> None:
        self.order = {s: i for i, (s, _) in enumerate(self.traced.bindings)}
        for s, _, _ in self.traced.inputs:
            self.symbol(s)
        for s, value in self.traced.bindings:
            self.bound[s] = self.opaque(value) if s in self.written else self.expand(value)
        self.outputs = [self.expand(e) for _, _, e in self.traced.outputs]
        self.materialized = self.live()

    def live(self) -> list[sp.Symbol]:
        """The bindings the outputs read as leaves, in trace order (an expansion that
        passed the budget may have marked others)."""
        seen: set[int] = set()
        work = [v for p in self.outputs for m in p for v, _ in m]
        while work:
            i = work.pop()
            if i in seen:
                continue
            seen.add(i)
            lf = self.leaves[i]
            if lf.symbol is not None and lf.symbol in self.bound:
                work += [v for m in self.bound[lf.symbol] for v, _ in m]
            elif lf.expr is not None:
                work += [self.ids[s] for s in lf.expr.free_symbols if s in self.ids]
            elif lf.unit_of is not None:
                work += list(lf.unit_of)
        live = [s for s in self.bound if self.ids.get(s) in seen]
        return sorted(live, key=self.order.__getitem__)

    def expand(self, e: sp.Expr) -> Poly:
        """``e`` as a polynomial, inlining bound values (largest dropped first) until
        the expansion fits in :data:`TERMS`."""
        children = sorted(
            (s for s in e.free_symbols if s in self.bound and s not in self.keep),
            key=lambda s: (-len(self.bound[s]), -self.order[s]),
        )
        for drop in range(len(children) + 1):
            inline = {s: self.bound[s] for s in children[drop:]}
            try:
                p = self.poly(e, inline, {})
            except _TooBig:
                continue
            if len(p) <= TERMS:
                return p
        return self.poly(e, {}, {}, keep=True)

    def poly(
        self,
        e: sp.Expr,
        inline: dict[sp.Symbol, Poly],
        memo: dict[sp.Expr, Poly],
        keep: bool = False,
    ) -> Poly:
        """``e`` over leaves; with ``keep``, a subexpression whose expansion passes the
        budget stays as written, an opaque leaf."""
        if e in memo:
            return memo[e]
        if keep and isinstance(e, (sp.Add, sp.Mul, sp.Pow)):
            try:
                p = self.poly(e, inline, memo)
            except _TooBig:
                p = self.opaque(e)
            memo[e] = p
            return p
        cap = 8 * TERMS
        if isinstance(e, sp.Symbol):
            p = inline[e] if e in inline else self.symbol(e)
        elif e.is_Rational:
            p = {(): _coef(int(e.p), int(e.q))} if e != 0 else {}
        elif isinstance(e, sp.Add):
            p = {}
            for a in e.args:
                _add_into(p, self.poly(a, inline, memo, keep))
            if len(p) > cap:
                raise _TooBig
        elif isinstance(e, sp.Mul):
            p = {(): 1}
            for f in self.normalized_factors(e, inline):
                p = _mul(p, f if isinstance(f, dict) else self.poly(f, inline, memo, keep), cap)
        elif isinstance(e, sp.Pow) and e.exp.is_Integer and e.exp > 0:
            base = self.poly(e.base, inline, memo, keep)
            p = {(): 1}
            for _ in range(int(e.exp)):
                p = _mul(p, base, cap)
        else:  # division, root, trig, selection, float
            p = self.opaque(e)
        memo[e] = p
        return p

    def opaque(self, e: sp.Expr) -> Poly:
        for s in sorted(e.free_symbols & self.bound.keys(), key=self.order.__getitem__):
            self.symbol(s)  # what it reads must be computed
        return self.leaf(e, lambda: _Leaf(expr=e))

    def normalized_factors(self, e: sp.Mul, inline: dict[sp.Symbol, Poly]) -> list[Any]:
        """The factors of ``e``, each member symbol times ``1/sqrt(S)`` of its own
        normalization taken together as one unit leaf."""
        factors: list[Any] = list(e.args)
        for i, f in enumerate(e.args):
            found = _unit_factor(f)
            if found is None:
                continue
            members, k = found
            for j, g in enumerate(factors):
                base, exp = (g.base, g.exp) if isinstance(g, sp.Pow) else (g, 1)
                if k == 0 or base not in members or not (isinstance(exp, int) or exp.is_Integer):
                    continue
                take = min(k, int(exp))
                factors[j] = (
                    self.unit_leaf(base, members, f)
                    if take == 1 and exp == 1
                    else (
                        _mul(
                            self.unit_power(base, members, f, take),
                            self.poly(base ** (int(exp) - take), inline, {}),
                            8 * TERMS,
                        )
                    )
                )
                k -= take  # fmt: skip
            root = sp.Pow(f.base, sp.Rational(-1, 2))
            factors[i] = root**k if k else sp.Integer(1)
        return factors

    def unit_leaf(self, member: sp.Symbol, members: tuple[sp.Symbol, ...], f: sp.Expr) -> Poly:
        return self.unit_power(member, members, f, 1)

    def unit_power(
        self, member: sp.Symbol, members: tuple[sp.Symbol, ...], f: sp.Expr, k: int
    ) -> Poly:
        root = sp.Pow(f.base, sp.Rational(-1, 2))
        self.poly(root, {}, {})
        self.symbol(member)
        rid, mid = self.ids[root], self.ids[member]
        p = self.leaf(("unit", member, root), lambda: _Leaf(unit_of=(mid, rid)))
        group = []
        for m in members:  # the whole group, so that the fact is known
            self.symbol(m)
            made = _Leaf(unit_of=(self.ids[m], rid))
            self.leaf(("unit", m, root), lambda made=made: made)  # type: ignore[misc]
            group.append(self.ids["unit", m, root])
        if tuple(group) not in self.groups:
            self.groups.append(tuple(group))
        return _mul({(): 1}, {((v, e * k),): c for ((v, e),), c in p.items()}, 8 * TERMS)

    # ---- numeric values of leaves, for facts and checks ---------------------------------------

    def values(
        self, inputs: dict[str, np.ndarray]
    ) -> tuple[list[np.ndarray], dict[sp.Symbol, np.ndarray]]:
        """The value of every leaf and of every binding on ``inputs``."""
        n = len(next(iter(inputs.values())))
        env: dict[sp.Symbol, np.ndarray] = {
            s: inputs[port][:, i] for s, port, i in self.traced.inputs
        }
        env[EPSILON] = np.full(n, PRECISIONS["float64"])
        vals: list[np.ndarray | None] = [None] * len(self.leaves)

        def leaf(i: int) -> np.ndarray:
            if vals[i] is None:
                vals[i] = compute(self.leaves[i])
            return vals[i]  # type: ignore[return-value]

        def poly(p: Poly) -> np.ndarray:
            acc = np.zeros(n)
            for m, c in p.items():
                term = np.full(n, float(c))
                for v, e in m:
                    term = term * leaf(v) ** e
                acc = acc + term
            return acc

        def symbol(s: sp.Symbol) -> np.ndarray:
            if s not in env:
                env[s] = poly(self.bound[s])
            return env[s]

        def compute(lf: _Leaf) -> np.ndarray:
            if lf.symbol is not None:
                return symbol(lf.symbol)
            if lf.unit_of is not None:
                return leaf(lf.unit_of[0]) * leaf(lf.unit_of[1])
            if lf.poly is not None:
                return poly(lf.poly)
            assert lf.expr is not None
            free = sorted(lf.expr.free_symbols, key=sp.default_sort_key)
            f = sp.lambdify(free, lf.expr, "numpy")
            with np.errstate(all="ignore"):
                return np.asarray(f(*[symbol(s) for s in free])) + np.zeros(n)

        with np.errstate(all="ignore"):
            leaves = [leaf(i) for i in range(len(self.leaves))]
            for s in self.bound:
                symbol(s)
        return leaves, env

    def squares(self, run: Sequence[sp.Symbol]) -> bool:
        """Does a value or output have a term of degree 2 or more in ``run``?"""
        ids = {self.ids[s] for s in run if s in self.ids}
        polys = [*self.outputs, *self.bound.values()]
        return any(sum(e for v, e in m if v in ids) >= 2 for p in polys for m in p)

    def unit_runs(self, inputs: dict[str, np.ndarray]) -> list[tuple[sp.Symbol, ...]]:
        """Runs of 4 or 3 consecutive bindings that are unit on every sample (a
        product of unit quaternions, say)."""
        _, env = self.values(inputs)
        seq = [s for s, _ in self.traced.bindings]
        runs = []
        i = 0
        while i < len(seq):
            for size in (4, 3):
                run = tuple(seq[i : i + size])
                if len(run) == size and np.all(np.abs(sum(env[s] ** 2 for s in run) - 1) < 1e-12):
                    runs.append(run)
                    i += size - 1
                    break
            i += 1
        return runs

    def detect_units(self, declared: Sequence[Unit], runs: Sequence[tuple[sp.Symbol, ...]]) -> None:
        """Declared groups, then the unit runs of bindings that are all leaves."""
        by_port = {(port, i): s for s, port, i in self.traced.inputs}
        for fact in declared:
            self.groups.append(tuple(self.ids[by_port[fact.port, i]] for i in fact.indices))
        for run in runs:
            if all(s in self.materialized for s in run):
                self.groups.append(tuple(self.ids[s] for s in run))
        used: list[int] = []
        disjoint = []
        for g in self.groups:  # a leaf in two groups would make the reduction loop
            if not set(g) & set(used):
                disjoint.append(g)
                used += g
        self.groups = disjoint


def _norm_members(e: sp.Expr) -> tuple[sp.Expr, ...] | None:
    """The ``e_k`` of ``S**(-k/2)``, ``S = sum e_k**2``, if one of them is not a symbol."""
    if not (isinstance(e, sp.Pow) and e.exp.is_Rational and e.exp < 0 and e.exp.q in (1, 2)):
        return None
    if not isinstance(e.base, sp.Add):
        return None
    members = []
    for t in e.base.args:
        if not (isinstance(t, sp.Pow) and t.exp == 2) or t.base.is_Number:
            return None
        members.append(t.base)
    return tuple(members) if any(not isinstance(m, sp.Symbol) for m in members) else None


def materialize_normalized(traced: Traced) -> tuple[Traced, frozenset[sp.Symbol]]:
    """Each vector the program normalizes (``e_j / sqrt(sum e_k**2)``) bound as values,
    as ``algebra.let`` materializes a normalized operator, so that ``e_j / |e|`` is a
    member of a unit group however the vector was written; and the new bindings."""
    bindings = list(traced.bindings)
    outputs = list(traced.outputs)
    made: list[sp.Symbol] = []
    while True:
        exprs = [v for _, v in bindings] + [e for _, _, e in outputs]
        # innermost first: a vector normalized inside another is bound before it
        found = next((m for e in exprs for sub in sp.postorder_traversal(e)
                      if (m := _norm_members(sub)) is not None), None)  # fmt: skip
        if found is None:
            return Traced(traced.inputs, tuple(bindings), tuple(outputs)), frozenset(made)
        for m in found:
            if isinstance(m, sp.Symbol):
                continue
            sym = sp.Symbol(f"_nrm{len(made)}", real=True)
            made.append(sym)
            at = {s: i for i, (s, _) in enumerate(bindings)}
            after = max((at[s] + 1 for s in m.free_symbols if s in at), default=0)
            bindings = [(s, v.xreplace({m: sym})) for s, v in bindings]
            bindings.insert(after, (sym, m))
            outputs = [(port, i, e.xreplace({m: sym})) for port, i, e in outputs]


# ---- reduction and extraction -----------------------------------------------------------------


def _reduce(p: Poly, rules: dict[int, tuple[int, ...]]) -> Poly:
    """``p`` modulo ``w^2 = 1 - sum(others^2)`` for each leading ``w`` of ``rules``."""
    out: Poly = {}
    work = list(p.items())
    while work:
        m, c = work.pop()
        exps = dict(m)
        lead = next((v for v in sorted(exps) if v in rules and exps[v] >= 2), None)
        if lead is None:
            _add_into(out, {m: c})
            continue
        rest = _mono_div(m, ((lead, 2),))
        work.append((rest, c))
        for o in rules[lead]:
            work.append((_mono_mul(rest, ((o, 2),)), -c))
    return _sorted(out)


Use = tuple[Mono, Mono, Mono, Coef]  # term 1, term 2, co-kernel, scale
Key = tuple[Mono, Mono, int, int]  # k1, k2, r as numerator, denominator: k1 + r k2


def _pair(m1: Mono, c1: Coef, m2: Mono, c2: Coef) -> tuple[Key, Use]:
    """The two-term kernel of terms ``c1 m1`` and ``c2 m2`` (``m1 < m2``) and the use
    it has there: ``g (k1 + r k2)`` times ``scale``, ``g`` their greatest common factor."""
    g = _mono_gcd(m1, m2)
    k1, k2 = _mono_div(m1, g), _mono_div(m2, g)
    r, scale = (Fraction(c2, c1), c1) if k1 < k2 else (Fraction(c1, c2), c2)
    return (min(k1, k2), max(k1, k2), r.numerator, r.denominator), (m1, m2, g, scale)


def _key_cost(key: Key) -> int:
    """Operations the kernel ``k1 + r k2`` itself costs."""
    k1, k2, num, den = key
    num = abs(num)
    scaled = 0 if num & (num - 1) == 0 and den & (den - 1) == 0 else 1  # a power of two is free
    return max(_degree(k1) - 1, 0) + max(_degree(k2) - 1, 0) + scaled + 1


def _use_saving(key: Key, g: Mono) -> int:
    """Operations saved where ``g (k1 + r k2)`` replaces its two terms (an estimate:
    products are counted as if unshared)."""
    d1, d2, dg = _degree(key[0]), _degree(key[1]), _degree(g)
    before = max(dg + d1 - 1, 0) + max(dg + d2 - 1, 0) + 1
    return before - max(dg - 1, 0) - (1 if dg else 0)


def _extract(polys: list[Poly], new_leaf: Callable[[Poly], int]) -> list[Poly]:
    """Greedy kernel extraction over ``polys`` (changed in place and extended with
    the kernels' own polynomials, which take part in later steps).

    Each step takes the kernel of largest saving (the least key among equals), counted
    over its non-overlapping uses in each polynomial taken in term order, so the
    result is fixed by the input. The work is incremental: a step re-pairs only the
    terms it changed (not every pair of a changed polynomial) and re-counts only the
    kernels those pairs touch, through a heap whose stale entries are skipped. A step
    costs what it touches, not the size of the program, so that large programs (a
    chain of compositions) stay linear."""
    defines: dict[int, Key] = {}  # poly index -> the kernel it defines
    occ: list[dict[Key, list[Use]]] = []  # poly -> kernel -> every use, by (term 1, term 2)
    by_term: list[dict[Mono, set[Key]]] = []  # poly -> term -> kernels of its pairs (a superset)
    uses: list[dict[Key, tuple[list[Use], int]]] = []  # poly -> kernel -> (taken uses, saving)
    where: dict[Key, set[int]] = {}  # kernel -> the polys that use it
    saving: dict[Key, int] = {}  # kernel -> sum of its uses' savings
    cost: dict[Key, int] = {}
    heap: list[tuple[int, Key]] = []  # (minus the gain, kernel)

    def pair_into(i: int, m1: Mono, m2: Mono, touched: set[Key]) -> None:
        key, use = _pair(m1, polys[i][m1], m2, polys[i][m2])
        if key != defines.get(i):  # a kernel's own polynomial does not use itself
            occ[i].setdefault(key, []).append(use)
            by_term[i].setdefault(m1, set()).add(key)
            by_term[i].setdefault(m2, set()).add(key)
            touched.add(key)

    def settle(i: int, key: Key) -> None:
        """Re-count ``key`` in poly ``i`` from its uses there."""
        _, old = uses[i].pop(key, ([], 0))
        taken: set[Mono] = set()
        kept: list[Use] = []
        for use in occ[i].get(key, []):  # non-overlapping within one polynomial
            if use[0] not in taken and use[1] not in taken:
                taken |= {use[0], use[1]}
                kept.append(use)
        gain = sum(_use_saving(key, g) for _, _, g, _ in kept)
        if kept:
            uses[i][key] = (kept, gain)
            where.setdefault(key, set()).add(i)
        else:
            occ[i].pop(key, None)
            where.get(key, set()).discard(i)
        saving[key] = saving.get(key, 0) - old + gain
        if key not in cost:
            cost[key] = _key_cost(key)
        if saving[key] > cost[key]:  # only a kernel that saves can be chosen
            heapq.heappush(heap, (cost[key] - saving[key], key))

    def start(i: int) -> None:
        occ.append({})
        by_term.append({})
        uses.append({})
        touched: set[Key] = set()
        for m1, m2 in itertools.combinations(polys[i], 2):  # terms in order: m1 < m2
            pair_into(i, m1, m2, touched)
        for key in sorted(touched):
            settle(i, key)

    def change(i: int, new: Poly) -> None:
        """Poly ``i`` becomes ``new``: the pairs of the terms that changed are redone."""
        old = polys[i]
        changed = {m for m in old.keys() | new.keys() if old.get(m) != new.get(m)}
        touched: set[Key] = set()
        for m in sorted(changed & old.keys()):
            for key in by_term[i].pop(m, set()):
                if key in occ[i]:
                    occ[i][key] = [u for u in occ[i][key] if m not in (u[0], u[1])]
                    touched.add(key)
        polys[i] = new
        fresh = sorted(changed & new.keys())
        for m in fresh:
            for o in new:
                if o != m and not (o in changed and o < m):  # each new pair once
                    pair_into(i, min(m, o), max(m, o), touched)
        for key in sorted(touched):
            if key in occ[i]:
                occ[i][key].sort(key=lambda u: (u[0], u[1]))
            settle(i, key)

    for i in range(len(polys)):
        start(i)
    for _ in range(STEPS):
        while heap and heap[0][0] != cost[heap[0][1]] - saving[heap[0][1]]:
            heapq.heappop(heap)  # stale: the kernel's saving has changed since
        if not heap or heap[0][0] >= 0:
            break
        key = heap[0][1]
        k1, k2, num, den = key
        kernel: Poly = {k1: 1, k2: _coef(num, den)}
        t = new_leaf(dict(kernel))
        for i in sorted(where[key]):
            p = dict(polys[i])
            for m1, m2, g, scale in uses[i][key][0]:
                del p[m1], p[m2]
                _add_into(p, {_mono_mul(g, ((t, 1),)): scale})
            change(i, _sorted(p))
        defines[len(polys)] = key
        polys.append(kernel)
        start(len(polys) - 1)
    return polys


# ---- back to a traced program -----------------------------------------------------------------


def _emit(prog: _Program, polys: list[Poly], n_out: int, kernels: dict[int, int]) -> Traced:
    """The polynomials as a traced program: kernels and materialized values bound in
    dependency order, then the outputs."""
    names = {i: sp.Symbol(f"_rw{i}", real=True) for i in range(len(prog.leaves))}
    inputs = {prog.ids[s] for s, _, _ in prog.traced.inputs}
    mat = {prog.ids[s]: j for j, s in enumerate(prog.materialized)}
    bindings: list[tuple[sp.Symbol, sp.Expr]] = []
    done: set[int] = set(inputs)
    rename: dict[sp.Symbol, sp.Expr] = {s: s for s, _, _ in prog.traced.inputs}

    def poly_of(i: int) -> Poly:
        if i in kernels:
            return polys[kernels[i]]
        return polys[n_out + mat[i]]

    def expr(p: Poly) -> sp.Expr:
        terms = []
        for m, c in p.items():
            for v, _ in m:
                need(v)
            terms.append(sp.Rational(c.numerator, c.denominator)
                         * sp.Mul(*[names[v] ** e for v, e in m]))  # fmt: skip
        return sp.Add(*terms)

    def need(i: int) -> None:
        if i in done:
            return
        done.add(i)
        lf = prog.leaves[i]
        value: sp.Expr
        if lf.expr is not None:
            for s in sorted(lf.expr.free_symbols, key=sp.default_sort_key):
                if s in prog.ids:  # not EPSILON, which lowering binds
                    need(prog.ids[s])
            value = lf.expr.xreplace(rename)
        elif lf.unit_of is not None:
            # member / sqrt(S) as written: one division, not a reciprocal and a product
            root = prog.leaves[lf.unit_of[1]].expr
            assert root is not None
            need(lf.unit_of[0])
            for s in sorted(root.free_symbols, key=sp.default_sort_key):
                need(prog.ids[s])
            value = names[lf.unit_of[0]] * root.xreplace(rename)
        else:
            value = expr(poly_of(i))
        bindings.append((names[i], value))
        if lf.symbol is not None:
            rename[lf.symbol] = names[i]

    for i in inputs:
        names[i] = prog.leaves[i].symbol  # type: ignore[assignment]
    outs = [expr(p) for p in polys[:n_out]]
    outputs = tuple((port, i, e) for (port, i, _), e in zip(prog.traced.outputs, outs, strict=True))
    return Traced(prog.traced.inputs, tuple(bindings), outputs)


def _reduced(prog: _Program, eliminate: int | None) -> list[Poly]:
    """The outputs' and materialized values' polynomials, reduced eliminating member
    ``eliminate`` of each unit group (None: not reduced)."""
    polys = [_sorted(p) for p in prog.outputs] + [_sorted(prog.bound[s]) for s in prog.materialized]
    if eliminate is None:
        return polys
    rules = {}
    for g in prog.groups:
        lead = g[eliminate % len(g)]
        rules[lead] = tuple(v for v in g if v != lead)
    return [_reduce(p, rules) for p in polys]


def _candidate(prog: _Program, polys: list[Poly]) -> Traced:
    """``polys`` (of :func:`_reduced`) extracted, as a traced program."""
    polys = [dict(p) for p in polys]
    kernels: dict[int, int] = {}
    # extraction adds leaves; work on a copy so that candidates do not share them
    work = dataclasses.replace(prog, leaves=list(prog.leaves), ids=dict(prog.ids))

    def new_leaf(p: Poly) -> int:
        work.leaves.append(_Leaf(poly=p))
        kernels[len(work.leaves) - 1] = len(polys)  # _extract appends p at this index
        return len(work.leaves) - 1

    polys = _extract(polys, new_leaf)
    return _emit(work, polys, len(prog.outputs), kernels)


# ---- the stage --------------------------------------------------------------------------------


def replay(op: Operation, traced: Traced) -> Operation:
    """An operation whose body returns ``traced`` (over the same input symbols, which
    a trace recreates equal), its values materialized again with ``let``."""
    sizes = [p.layout.size for p in op.outputs]

    def body(*_views: Any) -> Any:
        env: dict[sp.Symbol, sp.Expr] = {}
        for s, value in traced.bindings:
            (env[s],) = let([value.xreplace(env)])
        flat = [e.xreplace(env) for _, _, e in traced.outputs]
        parts = tuple(flat[sum(sizes[:k]) : sum(sizes[: k + 1])] for k in range(len(sizes)))
        return parts if len(parts) > 1 else parts[0]

    return dataclasses.replace(op, body=body)


def compile_paper(op: Operation) -> Kernel:
    """The compile stage's kernel under the paper's convention (lower, optimize,
    reassociate), as ``pipeline.compile_operation`` builds it."""
    return reassociate(optimize(lower(op), None))


def _cost(c: Counts) -> tuple[int, ...]:
    return (c.total, c.mul, c.add, c.sqrt, c.trig, c.cmp)


def valid_inputs(op: Operation, constraints: Sequence[Unit], seed: int = 0) -> dict[str, Any]:
    """Random inputs: unit where declared, and off the unit sphere (quaternions scaled,
    frames perturbed) where not, so that an unwarranted reduction shows."""
    inputs = sample_inputs(op, SAMPLES, seed)
    rng = np.random.default_rng(seed + 1)
    declared = {(f.port, i) for f in constraints for i in f.indices}
    for port in op.inputs:
        x = inputs[port.name]
        for i in range(port.layout.size):
            if port.layout.kind in ("quat", "qv", "ht") and (port.name, i) not in declared:
                if port.layout.kind == "ht" and i >= 6:
                    continue
                if port.layout.kind == "qv" and i >= 4:
                    continue
                x[:, i] *= rng.uniform(0.5, 2.0, size=len(x)) if port.layout.kind != "ht" else (
                    1.0 + 0.1 * rng.normal(size=len(x)))  # fmt: skip
    return inputs


def agrees(a: Kernel, b: Kernel, inputs: dict[str, Any]) -> bool:
    """Do two kernels compute the same outputs (where the first is finite)?"""
    ea, eb = evaluate(a, inputs), evaluate(b, inputs)
    for port, x in ea.items():
        y = eb[port]
        ok = np.isfinite(x)
        scale = 1.0 + np.abs(x[ok])
        if not np.all(np.abs(x[ok] - y[ok]) <= TOLERANCE * scale):
            return False
    return True


@dataclass(frozen=True)
class Rewritten:
    """The cheapest verified program found: as an operation for the compile stage,
    its counts before and after (paper convention), which candidate it is, and its
    kernel as compiled under the paper's convention."""

    op: Operation
    before: Counts
    after: Counts
    form: str
    kernel: Kernel


def rewrite(op: Operation, constraints: Sequence[Unit] = ()) -> Rewritten:
    """The cheapest equivalent of ``op`` found (``op`` itself if nothing is cheaper),
    verified against ``op`` on random inputs valid under ``constraints``."""
    original = compile_paper(op)
    before = PAPER.count(original)
    inputs = valid_inputs(op, constraints)
    traced, normalized = materialize_normalized(op.trace())
    best = Rewritten(op, before, before, "as written", original)
    # the normalized vectors expanded like any value, or kept as written; a component
    # whose expansion passes the budget is kept as written in both
    expanded = _program(traced, constraints, inputs, frozenset())
    big = frozenset(s for s in normalized if len(expanded.bound[s]) > TERMS)
    if big:
        expanded = _program(traced, constraints, inputs, big)
    programs = [expanded]
    if normalized - big:
        programs.append(_program(traced, constraints, inputs, normalized))
    seen: set[tuple[tuple[tuple[Mono, Coef], ...], ...]] = set()
    for prog in programs:
        written = prog.written
        for eliminate in [None, *range(4)] if prog.groups else [None]:
            polys = _reduced(prog, eliminate)
            same = tuple(tuple(p.items()) for p in polys)
            if same in seen:  # the same polynomials as another candidate's
                continue
            seen.add(same)
            cand = replay(op, _candidate(prog, polys))
            kernel = compile_paper(cand)
            counts = PAPER.count(kernel)
            if _cost(counts) < _cost(best.after) and agrees(original, kernel, inputs):
                form = "extracted" if eliminate is None else (
                    f"reduced (member {eliminate}), extracted")  # fmt: skip
                best = Rewritten(cand, before, counts,
                                 form + _written_note(written, normalized),
                                 kernel)  # fmt: skip
    return best


def search(op: Operation) -> Operation:
    """The build's rewrite stage for one operation: the cheapest verified equivalent
    under the assumptions it declares (``op.unit``), documented with what it cost as
    written; ``op`` itself when nothing is cheaper or ``op.search`` is off."""
    if not op.search:
        return op
    facts = unit(op, *op.unit)
    _refuse_normalizing_a_unit_input(op, facts)
    done = rewrite(op, facts)
    if done.op is op:
        return op
    note = (f"The rewrite stage found this form ({done.form}); as written it costs "
            f"{done.before.summary()}.")  # fmt: skip
    return dataclasses.replace(done.op, doc=f"{op.doc}\n\n{note}" if op.doc else note)


def _refuse_normalizing_a_unit_input(op: Operation, facts: Sequence[Unit]) -> None:
    """An operation that divides by the norm of an input it assumes unit is a
    normalizer declared with the default assumption: say so rather than let the
    stage use a fact its inputs do not have."""
    traced = op.trace()
    symbol = {(port, i): s for s, port, i in traced.inputs}
    groups = {frozenset(symbol[f.port, i] for i in f.indices): f.port for f in facts}
    for e in [v for _, v in traced.bindings] + [e for _, _, e in traced.outputs]:
        for sub in sp.preorder_traversal(e):
            if not (isinstance(sub, sp.Pow) and sub.exp in (sp.S.Half, -sp.S.Half, -1)
                    and isinstance(sub.base, sp.Add)):  # fmt: skip
                continue
            terms = sub.base.args
            if all(isinstance(t, sp.Pow) and t.exp == 2 and isinstance(t.base, sp.Symbol)
                   for t in terms):  # fmt: skip
                port = groups.get(frozenset(t.base for t in terms))
                if port is not None:
                    raise SpecError(
                        f"operation {op.name!r} divides by the norm of input {port!r}, which "
                        "it assumes unit (HT and QV inputs are assumed rigid unless unit= "
                        "says otherwise); declare unit=() if its inputs need not be unit"
                    )


def _written_note(written: frozenset[sp.Symbol], normalized: frozenset[sp.Symbol]) -> str:
    if not written:
        return ""
    return ", normalized vectors as written" if written == normalized else (
        ", some normalized vectors as written")  # fmt: skip


def _program(
    traced: Traced,
    constraints: Sequence[Unit],
    inputs: dict[str, np.ndarray],
    written: frozenset[sp.Symbol],
) -> _Program:
    """``traced`` over leaves with its unit groups.

    A run of bindings found unit is kept as a leaf (never inlined) where a value
    then uses it quadratically, so that the reduction applies to it: the product
    of a chain of unit quaternions is rotated by as the unit quaternion it is, not
    as its expansion over the chain's inputs. A run used only linearly (the
    columns of R(q) in R v) is inlined as any value is."""
    # the runs are found on the program with nothing inlined, which is cheap to build
    direct = _Program(traced, keep=frozenset(s for s, _ in traced.bindings), written=written)
    direct.build()
    runs = direct.unit_runs(inputs)
    prog = _Program(traced, keep=frozenset(s for r in runs for s in r), written=written)
    prog.build()
    quadratic = [r for r in runs if prog.squares(r)]
    if quadratic != runs:
        prog = _Program(traced, keep=frozenset(s for r in quadratic for s in r), written=written)
        prog.build()
    prog.detect_units(constraints, runs)
    return prog


def rewrite_traced(op: Operation, constraints: Sequence[Unit] = ()) -> Traced:
    """:func:`rewrite` as a traced program (expressions in, cheaper expressions out)."""
    return rewrite(op, constraints).op.trace()
