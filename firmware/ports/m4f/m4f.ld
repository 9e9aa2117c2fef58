/* Cortex-M4F on QEMU's mps2-an386: code in the 4 MiB ZBT SSRAM at 0x00000000 (flash stand-in), data in
 * the 4 MiB SSRAM at 0x20000000. */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 4M
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 4M
}
INCLUDE m4f_sections.ld
