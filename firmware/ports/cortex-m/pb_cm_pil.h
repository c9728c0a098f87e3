/*
 * pb_cm_pil.h - the port's own serial frames (processor-in-the-loop).
 *
 * Not DBC messages: the DBC (pipebot.dbc, owned by the templates) is the
 * application's wire; these are the port's, in the same framing
 * (pb_serial_frame.h), with serial msg_ids the DBC does not use (the
 * firmware checks at boot that pb_msg_can_id_of_serial() maps none of
 * them; if one were mapped, the port would pass that id to the app and
 * never send or answer it). The harness ignores unknown ids, so a harness
 * that does not know them is not disturbed. hil/links/pil/frames.py decodes them.
 * Every frame the firmware sends, these included, takes the next number of
 * its one transmit sequence.
 *
 * 0x7E PIL_CYCLES  firmware -> harness, 4 bytes: u32 LE, SysTick ticks
 *      (CLKSOURCE = CPU clock) from the read just before pb_ctrl_step_q to
 *      the read just after it, in the period whose TORQUE follows
 *      immediately. Sent only in periods that ran the controller (RUN).
 *      On hardware these are CPU cycles; under QEMU -icount shift=N the
 *      SysTick counts virtual time, 1e9/PB_CM_CPU_HZ ns per tick, and every
 *      instruction is 2^N ns, so instructions = round(ticks * (1e9 /
 *      PB_CM_CPU_HZ) / 2^N) (hil/links/pil/frames.py: ticks_to_instructions).
 *      Interrupts are masked between the two reads, so nothing else is
 *      counted.
 *
 * 0x7F PIL_HELLO   harness -> firmware, 0 or 1 byte:
 *        0 bytes: a query; the application is left as it is.
 *        1 byte:  MODE (0 lockstep, 1 realtime): start a new session: the
 *                 application is initialised in MODE (pb_app_init), the
 *                 receive sequence and the link timeout are re-armed.
 *      Answered (not counted by the application, no sequence check) with
 *      0x7F PIL_HELLO firmware -> harness, 8 bytes:
 *        u32 LE  PB_DESIGN_HASH32
 *        u8      MODE now (0 lockstep, 1 realtime)
 *        u8      CORE: 3 (Cortex-M3) or 4 (Cortex-M4)
 *        u16 LE  stack bytes used since reset (high-water mark of the
 *                painted stack)
 *      Without a HELLO the firmware runs in PB_CM_DEFAULT_MODE (lockstep
 *      unless compiled with -DPB_CM_DEFAULT_MODE=1): the run mode is a
 *      boot-time choice, made by the first HELLO, with a compile-time default.
 *
 * 0x7D PIL_FAULT   firmware -> harness, 8 bytes, from the HardFault handler:
 *        u32 LE stacked PC, u32 LE CFSR. The firmware then stops.
 *        (A test build, -DPB_CM_FAULT_INJECT, takes a HELLO with MODE 0xFA
 *        as an order to execute an undefined instruction; the normal image
 *        has no such path.)
 * 0x7C PIL_UNEXPECTED firmware -> harness, 8 bytes, from any other
 *      exception that has no handler: u32 LE IPSR (exception number),
 *      u32 LE stacked PC. The firmware then stops.
 */
#ifndef PB_CM_PIL_H
#define PB_CM_PIL_H

#define PB_PIL_UNEXPECTED_ID 0x7Cu
#define PB_PIL_FAULT_ID 0x7Du
#define PB_PIL_CYCLES_ID 0x7Eu
#define PB_PIL_HELLO_ID 0x7Fu

#ifndef PB_CM_DEFAULT_MODE
#define PB_CM_DEFAULT_MODE 0 /* PB_RUN_LOCKSTEP */
#endif

#endif /* PB_CM_PIL_H */
