/* ARM MPS2 FPGA images AN385 (M3), AN386 (M4), AN500 (M7) as QEMU models them: 4 MiB
   SSRAM1 at 0 holds the image, SSRAM2 at 0x20000000 the data. The lengths below are the
   budget this firmware is held to, not the boards' sizes: 256 KiB of flash, 64 KiB of RAM. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 64K
}
