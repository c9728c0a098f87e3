/*
 * pb_cm.ld - memory layout of the pipebot firmware on the MPS2 AN385
 * (Cortex-M3) and AN386 (Cortex-M4) boards, as QEMU models them:
 *
 *   0x00000000  ZBT SSRAM1, 4 MiB: code and constants (the "flash"; QEMU
 *               loads the ELF there and the core boots from its vector
 *               table at address 0)
 *   0x20000000  ZBT SSRAM2&3, 4 MiB: data
 *
 * The regions below are the product budget, not the boards' memories:
 * 16 KiB of flash and 4 KiB of RAM, so an image over budget does not link.
 *
 * RAM: the stack first (PB_STACK_SIZE, growing down towards 0x20000000:
 * an overflow leaves RAM instead of overwriting .data/.bss), then .data,
 * then .bss.
 */
ENTRY(pb_cm_reset)

MEMORY
{
    FLASH (rx)  : ORIGIN = 0x00000000, LENGTH = 16K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 4K
}

PB_STACK_SIZE = 1024;

SECTIONS
{
    .text :
    {
        KEEP(*(.isr_vector))
        *(.text .text.*)
        *(.rodata .rodata.*)
        . = ALIGN(4);
    } > FLASH

    /* libgcc's helpers may carry unwind entries; nothing unwinds here. */
    .ARM.exidx :
    {
        *(.ARM.exidx* .gnu.linkonce.armexidx.*)
    } > FLASH

    .stack (NOLOAD) :
    {
        . = ALIGN(8);
        _sstack = .;
        . = . + PB_STACK_SIZE;
        . = ALIGN(8);
        _estack = .;
    } > RAM

    .data :
    {
        . = ALIGN(4);
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH
    _sidata = LOADADDR(.data);

    .bss (NOLOAD) :
    {
        . = ALIGN(4);
        _sbss = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    /* No heap: nothing may ask for one. */
    ASSERT(!DEFINED(malloc) && !DEFINED(_sbrk) && !DEFINED(sbrk), "pipebot firmware links no heap")
}
