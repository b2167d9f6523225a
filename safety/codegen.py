"""Numba source generated from the one CasADi model of `safety.barriers`.

The barrier terms of Section III are defined once, as CasADi expressions
(`connectivity_term` for (2)–(7), `collision_term` for (8)–(12)).  The compiled law
kernel needs each term's value and its gradient ∇_{x_i} for one robot and one
neighbour at a time (per-pair terms over neighbour lists, combined per robot by (13)–(14)).
This module walks the instruction list of the CasADi Function (value, ca.gradient) and
writes it out, one instruction per line, as a plain Python function that Numba compiles:
the same operations in the same order as CasADi's virtual machine, so the numbers are the
same up to the last bit of the C library's log/pow.

The generated module is `safety/barrier_terms.py`, committed so that Numba can cache its
compiled code (a function built by exec cannot be cached).  A test regenerates it and
requires the file to be identical; after a change to the model run

    .venv/bin/python -m safety.codegen
"""

from __future__ import annotations

import sys
from pathlib import Path

import casadi as ca

from .barriers import collision_term, connectivity_term

TARGET = Path(__file__).with_name("barrier_terms.py")

# CasADi operation -> Python expression (x, y: the instruction's operands).  Comparisons and
# logic return 1.0/0.0 as in CasADi; IF_ELSE_ZERO(c, y) is y where c ≠ 0 and exactly 0 elsewhere
# (also when y is NaN: the branch not taken never leaks into the result).
_UNARY = {ca.OP_ASSIGN: "{x}", ca.OP_NEG: "-{x}", ca.OP_EXP: "math.exp({x})", ca.OP_LOG: "math.log({x})",
          ca.OP_SQRT: "math.sqrt({x})", ca.OP_SQ: "{x} * {x}", ca.OP_TWICE: "{x} + {x}", ca.OP_INV: "1.0 / {x}",
          ca.OP_FABS: "abs({x})", ca.OP_NOT: "1.0 if {x} == 0.0 else 0.0", ca.OP_SIN: "math.sin({x})",
          ca.OP_COS: "math.cos({x})", ca.OP_TANH: "math.tanh({x})", ca.OP_EXPM1: "math.expm1({x})",
          ca.OP_LOG1P: "math.log1p({x})",
          ca.OP_SIGN: "(1.0 if {x} > 0.0 else (-1.0 if {x} < 0.0 else 0.0))"}
_BINARY = {ca.OP_ADD: "{x} + {y}", ca.OP_SUB: "{x} - {y}", ca.OP_MUL: "{x} * {y}", ca.OP_DIV: "{x} / {y}",
           ca.OP_POW: "{x} ** {y}", ca.OP_CONSTPOW: "{x} ** {y}", ca.OP_LT: "1.0 if {x} < {y} else 0.0",
           ca.OP_LE: "1.0 if {x} <= {y} else 0.0", ca.OP_EQ: "1.0 if {x} == {y} else 0.0",
           ca.OP_NE: "1.0 if {x} != {y} else 0.0",
           ca.OP_AND: "1.0 if ({x} != 0.0 and {y} != 0.0) else 0.0",
           ca.OP_OR: "1.0 if ({x} != 0.0 or {y} != 0.0) else 0.0",
           ca.OP_IF_ELSE_ZERO: "{y} if {x} != 0.0 else 0.0",
           ca.OP_FMIN: "{x} if ({x} <= {y} or {y} != {y}) else {y}",  # std::fmin: a NaN operand loses
           ca.OP_FMAX: "{x} if ({x} >= {y} or {y} != {y}) else {y}"}


def function_source(f: ca.Function, name: str, arg_names: list[list[str]], doc: str) -> str:
    """Python source of a scalar function computing every output nonzero of the SX Function f.

    arg_names[i][k] names nonzero k of input i; the function returns the outputs' nonzeros
    as one flat tuple, in output order."""
    outputs = [[f"o{i}_{k}" for k in range(f.nnz_out(i))] for i in range(f.n_out())]
    lines = [f"def {name}({', '.join(a for arg in arg_names for a in arg)}):", f'    """{doc}"""']
    for k in range(f.n_instructions()):
        op, ins, outs = f.instruction_id(k), f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"    w{outs[0]} = {arg_names[ins[0]][ins[1]]}")
        elif op == ca.OP_OUTPUT:
            lines.append(f"    {outputs[outs[0]][outs[1]]} = w{ins[0]}")
        elif op == ca.OP_CONST:
            lines.append(f"    w{outs[0]} = {float(f.instruction_constant(k))!r}")
        elif op in _UNARY:
            lines.append(f"    w{outs[0]} = " + _UNARY[op].format(x=f"w{ins[0]}"))
        elif op in _BINARY:
            lines.append(f"    w{outs[0]} = " + _BINARY[op].format(x=f"w{ins[0]}", y=f"w{ins[1]}"))
        else:
            raise ValueError(f"CasADi operation {op} has no Python form in safety.codegen")
    lines.append(f"    return {', '.join(o for out in outputs for o in out)}")
    return "\n".join(lines) + "\n"


def _term_functions() -> list[tuple[ca.Function, str, list[list[str]], str]]:
    """(value, ∇_x value) of the two kinds of term, as CasADi Functions with scalar inputs."""
    x, xd, y, x0 = (ca.SX.sym(n, 2) for n in ("x", "xd", "y", "x0"))
    R, d_s, R_z, R_s = (ca.SX.sym(n) for n in ("R", "d_s", "R_z", "R_s"))
    conn = connectivity_term(x, xd, R, x0)
    coll = collision_term(x, xd, y, d_s, R_z, R_s)
    return [
        (ca.Function("conn", [x, xd, R, x0], [conn, ca.gradient(conn, x)]), "connectivity_term",
         [["x0", "x1"], ["xd0", "xd1"], ["R"], ["c0", "c1"]],
         "V_i0 of (2)-(7) and its gradient in x: (V, dV/dx0, dV/dx1)."),
        (ca.Function("coll", [x, xd, y, d_s, R_z, R_s], [coll, ca.gradient(coll, x)]), "collision_term",
         [["x0", "x1"], ["xd0", "xd1"], ["y0", "y1"], ["d_s"], ["R_z"], ["R_s"]],
         "V_ij = sigma q^2 of (8)-(12) with a robot or the human at y, and its gradient in x."),
    ]


def module_source() -> str:
    """The whole generated module `safety/barrier_terms.py`."""
    head = ['"""GENERATED by safety/codegen.py from the CasADi model in safety/barriers.py; do not edit.',
            "",
            "Regenerate with `.venv/bin/python -m safety.codegen` (a test checks that this file is current).",
            '"""', "", "import math", "", "from numba import njit", ""]
    body = []
    for f, name, args, doc in _term_functions():
        body += ["", "@njit(cache=True, inline=\"always\")", function_source(f, name, args, doc)]
    return "\n".join(head) + "\n".join(body)


def main() -> int:
    TARGET.write_text(module_source(), encoding="utf-8")
    print(f"wrote {TARGET}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
