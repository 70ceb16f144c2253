/* Struct layouts a library exports so that its ctypes mirrors are checked when empc/native.py loads it:
 * a table of (struct, field, offset, size) ending with a NULL struct name; a field "" gives sizeof. */
#ifndef EMPC_LAYOUT_H
#define EMPC_LAYOUT_H

#include <stddef.h>

typedef struct {
    const char *type, *field;
    size_t offset, size;
} EmpcLayout;

#define EMPC_FIELD(T, f) {#T, #f, offsetof(T, f), sizeof(((T *)0)->f)}
#define EMPC_SIZE(T) {#T, "", 0, sizeof(T)}
#define EMPC_END {NULL, NULL, 0, 0}

#endif
