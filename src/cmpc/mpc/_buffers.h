/*
 * The Python side of the C kernels (_step.c, longitudinal/_longstep.c): the buffers of one call,
 * each argument a C-contiguous array, checked for its type at the boundary so that a wrong array
 * is a TypeError or ValueError naming the function and the argument, never a crash.
 */
#ifndef CMPC_BUFFERS_H
#define CMPC_BUFFERS_H

#include <string.h>

#include <Python.h>

#define MAX_ARGS 32

/* The buffers of a call: each argument a C-contiguous buffer of doubles (bytes for "B" in the
 * format string), writable where the format letter is upper case ("d": read, "D": written). */
typedef struct {
    Py_buffer view[MAX_ARGS];
    int count;
} Buffers;

static void release(Buffers *b)
{
    for (int i = 0; i < b->count; i++) PyBuffer_Release(&b->view[i]);
    b->count = 0;
}

/* Acquire args[0..] by fmt ("d" / "D": float64, "b": uint8 or bool); -1 with an exception set. */
static int acquire(Buffers *b, PyObject *const *args, Py_ssize_t nargs, const char *fmt, const char *fname)
{
    Py_ssize_t want = (Py_ssize_t)strlen(fmt);
    b->count = 0;
    if (nargs < want || want > MAX_ARGS) {
        PyErr_Format(PyExc_TypeError, "%s: expected %zd arrays, got %zd arguments", fname, want, nargs);
        return -1;
    }
    for (Py_ssize_t i = 0; i < want; i++) {
        int write = fmt[i] == 'D';
        int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (write ? PyBUF_WRITABLE : 0);
        if (PyObject_GetBuffer(args[i], &b->view[i], flags) < 0) {
            release(b);
            return -1;
        }
        b->count++;
        const char *f = b->view[i].format ? b->view[i].format : "B";
        if (*f == '<' || *f == '=' || *f == '@') f++;
        int ok = (fmt[i] == 'b') ? (b->view[i].itemsize == 1 && (f[0] == '?' || f[0] == 'B') && f[1] == 0)
                                 : (b->view[i].itemsize == 8 && f[0] == 'd' && f[1] == 0);
        if (!ok) {
            PyErr_Format(PyExc_TypeError, "%s: argument %zd must be a contiguous %s array, got format '%s'", fname,
                         i, fmt[i] == 'b' ? "bool or uint8" : "float64", f);
            release(b);
            return -1;
        }
    }
    return 0;
}

static Py_ssize_t items(const Buffers *b, int i) { return b->view[i].len / b->view[i].itemsize; }
static double *dbl(const Buffers *b, int i) { return (double *)b->view[i].buf; }

static PyObject *size_error(Buffers *b, const char *fname, const char *what, Py_ssize_t got, Py_ssize_t want)
{
    release(b);
    PyErr_Format(PyExc_ValueError, "%s: %s has %zd entries, expected %zd", fname, what, got, want);
    return NULL;
}

/* 0 if buffer i has want[i] entries for every i < count; else -1 with the ValueError of the first
 * that has not (the buffers released). */
static int check_sizes(Buffers *b, const char *fname, const char *const *names, const Py_ssize_t *want, int count)
{
    for (int i = 0; i < count; i++)
        if (items(b, i) != want[i]) {
            size_error(b, fname, names[i], items(b, i), want[i]);
            return -1;
        }
    return 0;
}

#endif
