/*
 * xsave_setregset.c - does PTRACE_SETREGSET(NT_X86_XSTATE) with a buffer
 * shorter than the CPU's XSAVE area work, and does it set what it was given?
 *
 * This plays user-mode Linux on a CPU whose XSAVE area is larger than UML's
 * buffer (hil/vcan/xsave_shim.c): the parent reads a stopped child's state
 * into LEN bytes, changes the upper half of the child's ymm15 in that copy,
 * writes LEN bytes back and lets the child go on. The child exits 0 only if
 * its ymm15 then holds exactly the parent's new value.
 *
 * Usage: xsave_setregset LEN. Prints "set=RC errno=E child=S full=F" and
 * exits 0 when the call succeeded and the child saw the new value, else 1.
 */
#define _GNU_SOURCE
#include <cpuid.h>
#include <elf.h>
#include <errno.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ptrace.h>
#include <sys/uio.h>
#include <sys/wait.h>
#include <unistd.h>

#ifndef NT_X86_XSTATE
#define NT_X86_XSTATE 0x202
#endif

static const unsigned char before[32] = {1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16,
                                         17, 18, 19, 20, 21, 22, 23, 24, 25, 26, 27, 28, 29, 30, 31, 32};

static unsigned char expected_byte(unsigned i)
{
    return (unsigned char)(i < 16 ? before[i] : 0xA0u + i); /* the parent rewrites the upper 16 bytes */
}

static int child(void)
{
    unsigned char after[32];
    if (ptrace(PTRACE_TRACEME, 0, NULL, NULL) != 0) {
        return 3;
    }
    __asm__ volatile("vmovdqu %1, %%ymm15\n\t"
                     "int3\n\t"
                     "vmovdqu %%ymm15, %0"
                     : "=m"(after) : "m"(before) : "xmm15", "memory");
    for (unsigned i = 0; i < 32; i++) {
        if (after[i] != expected_byte(i)) {
            return 4;
        }
    }
    return 0;
}

int main(int argc, char **argv)
{
    unsigned int eax, full, ecx, edx, avx_size, avx_offset;
    if (argc != 2 || !__get_cpuid_count(0xD, 0, &eax, &full, &ecx, &edx) ||
        !__get_cpuid_count(0xD, 2, &avx_size, &avx_offset, &ecx, &edx) || avx_size < 256) {
        fprintf(stderr, "usage: xsave_setregset LEN (needs XSAVE with AVX)\n");
        return 2;
    }
    size_t len = strtoul(argv[1], NULL, 10);
    if (len < avx_offset + avx_size || len > full) {
        fprintf(stderr, "LEN must be in [%u, %u]\n", avx_offset + avx_size, full);
        return 2;
    }
    pid_t pid = fork();
    if (pid == 0) {
        _exit(child());
    }
    int status;
    if (waitpid(pid, &status, 0) != pid || !WIFSTOPPED(status)) {
        return 1;
    }
    unsigned char *buf = calloc(1, full);
    struct iovec iov = {.iov_base = buf, .iov_len = len};
    if (ptrace(PTRACE_GETREGSET, pid, (void *)NT_X86_XSTATE, &iov) != 0) {
        perror("PTRACE_GETREGSET");
        kill(pid, SIGKILL);
        return 1;
    }
    for (unsigned i = 16; i < 32; i++) {
        buf[avx_offset + 15 * 16 + (i - 16)] = expected_byte(i);
    }
    iov.iov_len = len;
    errno = 0;
    long rc = ptrace(PTRACE_SETREGSET, pid, (void *)NT_X86_XSTATE, &iov);
    int err = errno;
    ptrace(PTRACE_CONT, pid, NULL, NULL);
    waitpid(pid, &status, 0);
    int code = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    printf("set=%ld errno=%d child=%d full=%u\n", rc, err, code, full);
    return rc == 0 && code == 0 ? 0 : 1;
}
