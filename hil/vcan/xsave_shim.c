/*
 * xsave_shim.c - LD_PRELOAD wrapper around ptrace() for user-mode Linux 6.1.
 *
 * Why: UML reads a guest process's extended FPU state with
 * PTRACE_GETREGSET(NT_X86_XSTATE) into a buffer of its own fixed size and
 * writes it back with PTRACE_SETREGSET of the length the kernel returned. On
 * CPUs whose XSAVE area is larger than that buffer (AMX: 11,008 bytes against
 * UML's 2,696), the host kernel truncates the read and then refuses the
 * shorter write (xstateregs_set wants exactly the full size: EFAULT), so the
 * first guest process dies with "ptrace set fp regs failed, errno = 14" and
 * the guest kernel panics.
 *
 * What: a SETREGSET of NT_X86_XSTATE shorter than the host's full XSAVE size
 * (CPUID.(EAX=0DH,ECX=0).EBX, the size for the features XCR0 enables) is
 * padded to the full size. The caller's bytes are kept; the components that
 * lie beyond them are marked absent in the XSAVE header's XSTATE_BV, so the
 * kernel restores them in their initial state ("empty"). Every other call
 * goes straight to libc's ptrace. Where the buffer is already full-size this
 * shim changes nothing.
 *
 * Trace: with PIPEBOT_XSAVE_SHIM_TRACE set, the first padded call says so on
 * stderr (one line).
 */
#define _GNU_SOURCE
#include <cpuid.h>
#include <dlfcn.h>
#include <elf.h>
#include <errno.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ptrace.h>
#include <sys/uio.h>

#ifndef NT_X86_XSTATE
#define NT_X86_XSTATE 0x202
#endif

/* The XSAVE header follows the 512-byte legacy area; XSTATE_BV is its first word. */
#define XSAVE_HEADER_OFFSET 512u
#define XSAVE_MAX_COMPONENTS 19u

typedef long (*ptrace_fn)(int, pid_t, void *, void *);

static size_t full_xsave_size(void)
{
    unsigned int eax, ebx, ecx, edx;
    if (!__get_cpuid_count(0xD, 0, &eax, &ebx, &ecx, &edx)) {
        return 0;
    }
    return ebx;
}

/* Clear XSTATE_BV bits of components whose area is not wholly inside `len` bytes. */
static void mark_missing_components_absent(unsigned char *buf, size_t len)
{
    uint64_t bv;
    memcpy(&bv, buf + XSAVE_HEADER_OFFSET, sizeof bv);
    for (unsigned int i = 2; i < XSAVE_MAX_COMPONENTS; i++) {
        unsigned int size, offset, ecx, edx;
        if (!(bv & (1ull << i))) {
            continue;
        }
        if (!__get_cpuid_count(0xD, i, &size, &offset, &ecx, &edx) || (size_t)offset + size > len) {
            bv &= ~(1ull << i);
        }
    }
    memcpy(buf + XSAVE_HEADER_OFFSET, &bv, sizeof bv);
}

long ptrace(enum __ptrace_request request, ...)
{
    static ptrace_fn real_ptrace;
    static int traced;
    va_list ap;
    va_start(ap, request);
    pid_t pid = va_arg(ap, pid_t);
    void *addr = va_arg(ap, void *);
    void *data = va_arg(ap, void *);
    va_end(ap);

    if (real_ptrace == NULL) {
        real_ptrace = (ptrace_fn)dlsym(RTLD_NEXT, "ptrace");
        if (real_ptrace == NULL) {
            errno = ENOSYS;
            return -1;
        }
    }
    if (request != PTRACE_SETREGSET || (uintptr_t)addr != NT_X86_XSTATE || data == NULL) {
        return real_ptrace((int)request, pid, addr, data);
    }
    struct iovec *iov = data;
    size_t full = full_xsave_size();
    if (full == 0 || iov->iov_len >= full || iov->iov_len < XSAVE_HEADER_OFFSET + 64u) {
        return real_ptrace((int)request, pid, addr, data);
    }
    unsigned char *padded = calloc(1, full);
    if (padded == NULL) {
        errno = ENOMEM;
        return -1;
    }
    memcpy(padded, iov->iov_base, iov->iov_len);
    mark_missing_components_absent(padded, iov->iov_len);
    struct iovec whole = {.iov_base = padded, .iov_len = full};
    long rc = real_ptrace((int)request, pid, addr, &whole);
    int saved = errno;
    free(padded);
    if (!traced && getenv("PIPEBOT_XSAVE_SHIM_TRACE") != NULL) {
        traced = 1;
        fprintf(stderr, "pipebot xsave shim: padded PTRACE_SETREGSET(NT_X86_XSTATE) from %zu to %zu bytes: %s\n",
                iov->iov_len, full, rc == 0 ? "accepted" : strerror(saved));
    }
    errno = saved;
    return rc;
}
