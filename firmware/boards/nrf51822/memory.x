/* nRF51822 (xxAA, as on the BBC micro:bit v1): 256 KB flash, 16 KB RAM. Without a SoftDevice
   the application owns all of both. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 256K
  RAM   : ORIGIN = 0x20000000, LENGTH = 16K
}
