"""Copies the contact and bond laws with their lane helpers out of the solver's sources into
bond_law.inc and pair_law.inc (argv[2]), written in a type `real` that the includer defines.
Every floating literal becomes real(...), so that the float copy computes in float throughout."""
import re
import sys

repo, out = sys.argv[1], sys.argv[2]


def read(path):
    with open(f"{repo}/{path}") as f:
        return f.read()


def between(text, start, end, include_end=False):
    a = text.index(start)
    b = text.index(end, a)
    return text[a : b + (len(end) if include_end else 0)]


def as_real(code):
    code = code.replace("double", "real").replace("int32_t", "int")
    code = re.sub(r"(?<![\w.])(\d+\.\d+)(?![\w.])", r"real(\1)", code)
    code = code.replace("M_PI", "real(M_PI)")
    code = code.replace("#pragma omp simd reduction(| : slips)", "#pragma GCC ivdep")
    return code.replace("#pragma omp simd", "#pragma GCC ivdep")


law_attr = '__attribute__((noinline, target("avx2")))'
lanes = between(read("solver/tangent_plane.hpp"), "struct Lane3 {", "}  // namespace conedem")
bonds_cpp = read("solver/bonds.cpp")
bond = (
    lanes
    + between(bonds_cpp, "inline bool breaks_in_tension", "}  // namespace")
    + between(read("solver/bonds.hpp"), "struct BondBatch {", "};", include_end=True)
    + between(bonds_cpp, "template <bool kContact, bool kNormalDash, bool kShearDash>", "}  // namespace").replace(
        "CONEDEM_BOND_LAW_CLONES", law_attr
    )
)
pair = (
    lanes
    + between(read("solver/world.hpp"), "struct PairBatch {", "};", include_end=True)
    + between(read("solver/world.cpp"), "// pair_law's Coulomb pass.", "// The contact batch's loads onto the particles").replace(
        "CONEDEM_PAIR_LAW_CLONES", law_attr
    )
)
for name, code in (("bond_law.inc", bond), ("pair_law.inc", pair)):
    with open(f"{out}/{name}", "w") as f:
        f.write(as_real(code))
