# The inlined exp of the clump kernels (included by morpho/_clump_cy.pyx and by the test module
# morpho/_clump_testing.pyx).

cdef union _Bits:
    double d
    unsigned long long i


cdef double _EXP2_TABLE[64]
cdef int _t
for _t in range(64):
    _EXP2_TABLE[_t] = 2.0 ** (_t / 64.0)


cdef inline double _fexp(double z) noexcept nogil:
    # exp(z) for z in [-700, 700] (clamped), inlined: z = (64 m + j) ln2 / 64 + f with |f| <= ln2 / 128, exp(f) by its
    # degree-5 Taylor polynomial (truncation < 4e-17 relative), times the tabulated 2^(j / 64) and 2^m (exponent bits);
    # within a few ulp of libm's exp (checked in the tests)
    cdef double x, f, p
    cdef long long n
    if z > 700.0:
        z = 700.0
    elif z < -700.0:
        z = -700.0
    x = z * 92.33248261689366  # 64 / ln 2
    n = <long long>(x + 0.5) if x >= 0.0 else -<long long>(0.5 - x)
    f = (z - n * 0.010830424696223417) - n * 2.572804622327669e-14  # ln2 / 64 split in a head and a tail
    p = 1.0 / 120.0
    p = p * f + 1.0 / 24.0
    p = p * f + 1.0 / 6.0
    p = p * f + 0.5
    p = p * f + 1.0
    p = p * f + 1.0
    return p * _EXP2_TABLE[n & 63] * _pow2(n >> 6)


cdef inline double _pow2(long long n) noexcept nogil:
    cdef _Bits b
    b.i = <unsigned long long>(n + 1023) << 52
    return b.d
