/* QEMU's mps2-an505 (ARM MPS2 FPGA image AN505, Cortex-M33), in the Secure state it boots in: code in
   ZBT SSRAM1 (its Secure alias, where the Secure vector table is at reset), data in ZBT SSRAM2/3. */
MEMORY
{
  FLASH : ORIGIN = 0x10000000, LENGTH = 4M
  RAM : ORIGIN = 0x38000000, LENGTH = 4M
}
