"""Generate the log-domain PSE support kernels of dem/_contact_body.pxi (included by dem/_contact.pyx):
``_pse_support_core`` (one body) and ``_pse_support_core2`` (two bodies, the same statements interleaved one by one
so that the two independent chains of transcendental functions overlap in the processor). Both come from the one
statement list below, so they cannot drift apart; ``tests/test_contact.py`` checks that dem/_contact_body.pxi
contains exactly this output, and that the two kernels agree bit for bit.

    python scripts/gen_pse_support.py            # print the two functions (paste into dem/_contact_body.pxi)
    python scripts/gen_pse_support.py --check    # exit 1 if dem/_contact_body.pxi differs
"""
import os
import sys

STMTS = [
    "rx{s} = sh{s}[0] if n{s}[0] >= 0.0 else sh{s}[1]",
    "ry{s} = sh{s}[2] if n{s}[1] >= 0.0 else sh{s}[3]",
    "rz{s} = sh{s}[4] if n{s}[2] >= 0.0 else sh{s}[5]",
    "a{s} = fabs(n{s}[0]) * rx{s}",
    "b{s} = fabs(n{s}[1]) * ry{s}",
    "c{s} = fabs(n{s}[2]) * rz{s}",
    "sw{s} = 1 if a{s} < b{s} else 0",
    "ma{s} = b{s} if sw{s} else a{s}",
    "mi{s} = a{s} if sw{s} else b{s}",
    "la{s} = _flog2(ma{s})",
    "lt{s} = _flog2(mi{s}) - la{s}",
    "lc{s} = _flog2(c{s})",
    "X{s} = _fexp2((k1{s} + 1.0) * lt{s})",
    "LG{s} = _flog2(1.0 + X{s})",
    "lgc{s} = lc{s} - (la{s} + (1.0 - 0.5 * sh{s}[6]) * LG{s})",
    "zb{s} = 1 if lgc{s} > 0.0 else 0",
    "lu{s} = -lgc{s} if zb{s} else lgc{s}",
    "Y{s} = _fexp2((k2{s} + 1.0) * lu{s})",
    "LH{s} = _flog2(1.0 + Y{s})",
    "E{s} = -0.5 * sh{s}[6] * LG{s} - 0.5 * sh{s}[7] * LH{s}",
    "Ul{s} = k2{s} * lu{s}",
    "Ls{s} = E{s} + Ul{s} if zb{s} else E{s}",
    "Lz{s} = -0.5 * sh{s}[7] * LH{s} + (0.0 if zb{s} else Ul{s})",
    "xM{s} = _fexp2(Ls{s})",
    "xm{s} = _fexp2(Ls{s} + k1{s} * lt{s})",
    "zz{s} = _fexp2(Lz{s})",
    "px{s} = xm{s} if sw{s} else xM{s}",
    "py{s} = xM{s} if sw{s} else xm{s}",
    "out{s}[0] = rx{s} * px{s} if n{s}[0] >= 0.0 else -rx{s} * px{s}",
    "out{s}[1] = ry{s} * py{s} if n{s}[1] >= 0.0 else -ry{s} * py{s}",
    "out{s}[2] = rz{s} * zz{s} if n{s}[2] >= 0.0 else -rz{s} * zz{s}",
    "if info{s} != NULL:",
    "    info{s}.ok = 1 if (n{s}[0] != 0.0 and n{s}[1] != 0.0 and n{s}[2] != 0.0) else 0",
    "    info{s}.G = 1.0 + X{s}",
    "    info{s}.Tt = X{s}",
    "    info{s}.ab = 1 - sw{s}",
    "    info{s}.H = 1.0 + Y{s}",
    "    info{s}.Uu = Y{s}",
    "    info{s}.gc = 1 - zb{s}",
]
DBL = "rx ry rz a b c ma mi la lt lc X LG lgc lu Y LH E Ul Ls Lz xM xm zz px py".split()
INT = "sw zb".split()

def block(suffixes, ind="    "):
    lines = []
    for s in suffixes:
        lines.append(ind + "cdef double " + ", ".join(v + s for v in DBL))
        lines.append(ind + "cdef int " + ", ".join(v + s for v in INT))
    i = 0
    while i < len(STMTS):
        if STMTS[i].startswith("if "):
            grp = [STMTS[i]]
            j = i + 1
            while j < len(STMTS) and STMTS[j].startswith("    "):
                grp.append(STMTS[j]); j += 1
            for s in suffixes:
                for g in grp:
                    lines.append(ind + g.format(s=s))
            i = j
        else:
            for s in suffixes:
                lines.append(ind + STMTS[i].format(s=s))
            i += 1
    return "\n".join(lines)

single = '''cdef inline void _pse_support_core(const double* sh, double k1, double k2, const double* n, double* out,
                                   SupInfo* info) noexcept nogil:
    """PSE support point in the local frame, log domain (see _pse_support_local for the preconditions: no component
    below 1e-150 in magnitude unless exactly zero, max(|nx| rx, |ny| ry) > 0)."""
''' + block([""]) + "\n"
pair = '''cdef inline void _pse_support_core2(const double* sh_a, double k1_a, double k2_a, const double* n_a, double* out_a,
                                    SupInfo* info_a, const double* sh_b, double k1_b, double k2_b, const double* n_b,
                                    double* out_b, SupInfo* info_b) noexcept nogil:
    """_pse_support_core for two bodies at once, statement by statement interleaved: the two dependency chains of
    transcendental functions are independent, so the processor overlaps them (bit-identical to two single calls)."""
''' + block(["_a", "_b"]) + "\n"


def generated():
    """The Cython text of both kernels, as it stands in dem/_contact_body.pxi."""
    return single + "\n\n" + pair


if __name__ == "__main__":
    if "--check" in sys.argv[1:]:
        path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "dem",
                            "_contact_body.pxi")
        with open(path) as fh:
            ok = generated() in fh.read()
        print("dem/_contact_body.pxi matches" if ok else "dem/_contact_body.pxi differs from the generator")
        sys.exit(0 if ok else 1)
    sys.stdout.write(generated())
