# NumPy views of the State's C arrays (included by dem/_engine.pyx and dem/_engine_testing.pyx, before the
# contact fields dem/_contact_fields.pxi that use them).


cdef object _view_d(double* ptr, int n, int width):
    """NumPy view (n,) or (n, width) of a C array (no copy; valid while the array lives)."""
    cdef cnp.npy_intp dims[2]
    if n == 0 or ptr == NULL:
        return np.zeros(0) if width == 1 else np.zeros((0, width))
    dims[0] = n
    dims[1] = width
    return cnp.PyArray_SimpleNewFromData(1 if width == 1 else 2, dims, cnp.NPY_DOUBLE, ptr)


cdef object _view_i(int* ptr, int n, int width):
    cdef cnp.npy_intp dims[2]
    if n == 0 or ptr == NULL:
        return np.zeros(0, np.int32) if width == 1 else np.zeros((0, width), np.int32)
    dims[0] = n
    dims[1] = width
    return cnp.PyArray_SimpleNewFromData(1 if width == 1 else 2, dims, cnp.NPY_INT32, ptr)
