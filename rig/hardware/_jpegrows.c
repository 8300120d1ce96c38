/* rig.hardware._jpegrows: decode only some rows and columns of a baseline JPEG (libjpeg-turbo's
 * jpeg_skip_scanlines and jpeg_crop_scanline), into the caller's full-size BGR buffer.
 *
 * A tracked frame needs a few marker windows of a 720p picture: the rows between them are only entropy-decoded
 * (no IDCT, upsampling or colour conversion), and columns outside the windows' span are not converted at all.
 * Inside what is decoded the pixels are those of a whole-picture decode, except at the right crop edge, where the
 * chroma upsampler lacks its neighbour (rig/hardware/_jpeg.py keeps a margin). Warnings (corrupt or truncated
 * data) are errors, as simplejpeg's strict mode makes them for the whole-picture decode: a frame decodes the same
 * way live and in replay or not at all.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <setjmp.h>
#include <stdio.h>
#include <string.h>
#include <jpeglib.h>

typedef struct {
    struct jpeg_error_mgr pub;
    jmp_buf jump;
    char message[JMSG_LENGTH_MAX];
} rig_error;

static void rig_error_exit(j_common_ptr cinfo) {
    rig_error *err = (rig_error *)cinfo->err;
    (*cinfo->err->format_message)(cinfo, err->message);
    longjmp(err->jump, 1);
}

static void rig_emit_message(j_common_ptr cinfo, int level) {
    rig_error *err = (rig_error *)cinfo->err;
    if (level < 0) {     /* a warning: corrupt data the decoder would paper over */
        if (err->pub.num_warnings == 0)
            (*cinfo->err->format_message)(cinfo, err->message);
        err->pub.num_warnings++;
    }
}

/* 0 on success; else 1 with err->message set. rows: n (y0, y1) pairs, sorted and disjoint. */
static int decode_rows(const unsigned char *data, size_t size, unsigned char *out, int width, int height,
                       const int *rows, Py_ssize_t n, int x0, int x1, rig_error *err) {
    struct jpeg_decompress_struct cinfo;
    cinfo.err = jpeg_std_error(&err->pub);
    err->pub.error_exit = rig_error_exit;
    err->pub.emit_message = rig_emit_message;
    err->message[0] = 0;
    if (setjmp(err->jump)) {
        jpeg_destroy_decompress(&cinfo);
        return 1;
    }
    jpeg_create_decompress(&cinfo);
    jpeg_mem_src(&cinfo, data, (unsigned long)size);
    if (jpeg_read_header(&cinfo, TRUE) != JPEG_HEADER_OK) {
        snprintf(err->message, sizeof err->message, "no image in the data");
        jpeg_destroy_decompress(&cinfo);
        return 1;
    }
    cinfo.out_color_space = JCS_EXT_BGR;
    jpeg_start_decompress(&cinfo);
    if ((int)cinfo.output_width != width || (int)cinfo.output_height != height || cinfo.output_components != 3) {
        snprintf(err->message, sizeof err->message, "the picture is %ux%u, not %dx%d",
                 cinfo.output_width, cinfo.output_height, width, height);
        jpeg_destroy_decompress(&cinfo);
        return 1;
    }
    JDIMENSION xoff = (JDIMENSION)x0, xw = (JDIMENSION)(x1 - x0);
    if (x0 > 0 || x1 < width)
        jpeg_crop_scanline(&cinfo, &xoff, &xw);      /* xoff moves down to an iMCU boundary */
    for (Py_ssize_t i = 0; i < n; i++) {
        JDIMENSION y0 = (JDIMENSION)rows[2 * i], y1 = (JDIMENSION)rows[2 * i + 1];
        if (cinfo.output_scanline < y0)
            jpeg_skip_scanlines(&cinfo, y0 - cinfo.output_scanline);
        while (cinfo.output_scanline < y1) {
            JSAMPROW row = out + ((size_t)cinfo.output_scanline * width + xoff) * 3;
            jpeg_read_scanlines(&cinfo, &row, 1);
        }
    }
    /* The rest is entropy-decoded too (a skip to the very end would not read it), so that a truncated or corrupt
       frame fails here as in a whole decode. The last row is decoded into its place in out (undefined there). */
    if (cinfo.output_scanline < cinfo.output_height) {
        jpeg_skip_scanlines(&cinfo, cinfo.output_height - 1 - cinfo.output_scanline);
        JSAMPROW row = out + ((size_t)cinfo.output_scanline * width + xoff) * 3;
        jpeg_read_scanlines(&cinfo, &row, 1);
    }
    jpeg_finish_decompress(&cinfo);
    int warned = err->pub.num_warnings > 0;
    jpeg_destroy_decompress(&cinfo);
    return warned;
}

static PyObject *py_decode(PyObject *self, PyObject *args) {
    Py_buffer data, out, rows;
    int width, height, x0, x1;
    (void)self;
    if (!PyArg_ParseTuple(args, "y*w*iiy*ii", &data, &out, &width, &height, &rows, &x0, &x1))
        return NULL;
    PyObject *result = NULL;
    Py_ssize_t n = rows.len / (Py_ssize_t)(2 * sizeof(int));
    const int *r = (const int *)rows.buf;
    int ok = width > 0 && height > 0 && out.len >= (Py_ssize_t)width * height * 3 && 0 <= x0 && x0 < x1 &&
             x1 <= width && rows.len == n * (Py_ssize_t)(2 * sizeof(int));
    for (Py_ssize_t i = 0; ok && i < n; i++)
        ok = 0 <= r[2 * i] && r[2 * i] < r[2 * i + 1] && r[2 * i + 1] <= height && (i == 0 || r[2 * i - 1] <= r[2 * i]);
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "bad arguments: a buffer of height*width*3 bytes, 0 <= x0 < x1 <= width, "
                                          "and sorted disjoint row ranges within the height");
        goto done;
    }
    rig_error err;
    int failed;
    Py_BEGIN_ALLOW_THREADS
    failed = decode_rows((const unsigned char *)data.buf, (size_t)data.len, (unsigned char *)out.buf, width, height,
                         r, n, x0, x1, &err);
    Py_END_ALLOW_THREADS
    if (failed) {
        PyErr_SetString(PyExc_ValueError, err.message[0] ? err.message : "corrupt JPEG data");
        goto done;
    }
    result = Py_None;
    Py_INCREF(result);
done:
    PyBuffer_Release(&data);
    PyBuffer_Release(&out);
    PyBuffer_Release(&rows);
    return result;
}

static PyMethodDef methods[] = {
    {"decode", py_decode, METH_VARARGS,
     "decode(data, out, width, height, rows, x0, x1): decode the JPEG ``data`` into ``out`` (height*width*3 bytes, "
     "BGR) only in the row ranges ``rows`` (int32 (y0, y1) pairs, sorted, disjoint) and columns [x0, x1) (widened "
     "to the JPEG's block grid). Raises ValueError for a corrupt or truncated JPEG."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_jpegrows",
                                    "Partial JPEG decoding for tracked frames (libjpeg-turbo).", -1, methods};

PyMODINIT_FUNC PyInit__jpegrows(void) { return PyModule_Create(&module); }
