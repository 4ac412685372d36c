/* QEMU's mps3-an547 (ARM MPS3 FPGA image AN547, Corstone SSE-300 with a Cortex-M55), in the Secure
   state it boots in: code in the ITCM (where the Secure vector table is at reset), data in the DTCM. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 512K
  RAM : ORIGIN = 0x20000000, LENGTH = 512K
}
