/* Cortex-M4F on QEMU's ast1030-evb: QEMU loads the image into the 768 KiB SRAM at 0x00000000; code in its first
 * 512 KiB, data and the stack in the rest. Sections as in m4f.ld. */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 512K
    RAM (rwx)  : ORIGIN = 0x00080000, LENGTH = 256K
}
INCLUDE m4f_sections.ld
