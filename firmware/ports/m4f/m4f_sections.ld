/* The sections of every M4F image (m4f.ld, ast1030.ld give the MEMORY regions FLASH and RAM): vector table
 * first, .data loaded after the code and copied to RAM by startup.c, the stack at the top of RAM, newlib's
 * heap (semihosting stdio in the test runner only, never the policy) from `end`. */
ENTRY(nc_reset_handler)
_stack_top = ORIGIN(RAM) + LENGTH(RAM);
SECTIONS
{
    .text : {
        KEEP(*(.vectors))
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH
    .ARM.exidx : { *(.ARM.exidx*) } > FLASH
    _data_load = LOADADDR(.data);
    .data : {
        _data_start = .;
        *(.data*)
        . = ALIGN(4);
        _data_end = .;
    } > RAM AT > FLASH
    .bss (NOLOAD) : {
        _bss_start = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        _bss_end = .;
    } > RAM
    end = .;
    __end__ = .;
}
