//! nRF51822 (Cortex-M0, 256 KB flash, 16 KB RAM; QEMU `microbit`). UART0 on the BBC micro:bit's
//! USB-serial pins (TX P0.24, RX P0.25) at 115200 8N1. The nRF51's Cortex-M0 has no SysTick,
//! so timing uses TIMER0 as a 32-bit counter at 16 MHz. Register addresses: nRF51 Series
//! Reference Manual v3.0.

use super::{Reg, SerialPort, TickTimer};

pub const NAME: &str = "nrf51822";
pub const CPU: &str = "cortex-m0";

const GPIO: usize = 0x5000_0000;
const GPIO_OUTSET: Reg = Reg(GPIO + 0x508);
const GPIO_DIRSET: Reg = Reg(GPIO + 0x518);
const TX_PIN: u32 = 24;
const RX_PIN: u32 = 25;

const UART0: usize = 0x4000_2000;
const UART_STARTRX: Reg = Reg(UART0 + 0x000);
const UART_STARTTX: Reg = Reg(UART0 + 0x008);
const UART_RXDRDY: Reg = Reg(UART0 + 0x108);
const UART_TXDRDY: Reg = Reg(UART0 + 0x11C);
const UART_ENABLE: Reg = Reg(UART0 + 0x500);
const UART_PSELTXD: Reg = Reg(UART0 + 0x50C);
const UART_PSELRXD: Reg = Reg(UART0 + 0x514);
const UART_RXD: Reg = Reg(UART0 + 0x518);
const UART_TXD: Reg = Reg(UART0 + 0x51C);
const UART_BAUDRATE: Reg = Reg(UART0 + 0x524);
const UART_ENABLE_ON: u32 = 4;
const BAUD_115200: u32 = 0x01D7_E000;

const TIMER0: usize = 0x4000_8000;
const TIMER_START: Reg = Reg(TIMER0 + 0x000);
const TIMER_CAPTURE0: Reg = Reg(TIMER0 + 0x040);
const TIMER_MODE: Reg = Reg(TIMER0 + 0x504);
const TIMER_BITMODE: Reg = Reg(TIMER0 + 0x508);
const TIMER_PRESCALER: Reg = Reg(TIMER0 + 0x510);
const TIMER_CC0: Reg = Reg(TIMER0 + 0x540);
const MODE_TIMER: u32 = 0;
const BITMODE_32: u32 = 3;

pub struct Board {
    pub serial: Uart0,
    pub timer: Timer0,
}

pub fn init() -> Board {
    // TX idles high: drive the pin before the UART takes it over.
    GPIO_OUTSET.write(1 << TX_PIN);
    GPIO_DIRSET.write(1 << TX_PIN);
    UART_PSELTXD.write(TX_PIN);
    UART_PSELRXD.write(RX_PIN);
    UART_BAUDRATE.write(BAUD_115200);
    UART_ENABLE.write(UART_ENABLE_ON);
    UART_STARTRX.write(1);
    UART_STARTTX.write(1);

    TIMER_MODE.write(MODE_TIMER);
    TIMER_BITMODE.write(BITMODE_32);
    TIMER_PRESCALER.write(0);
    TIMER_START.write(1);
    Board { serial: Uart0(()), timer: Timer0(()) }
}

pub struct Uart0(());

impl SerialPort for Uart0 {
    fn read_byte(&mut self) -> u8 {
        while UART_RXDRDY.read() == 0 {}
        // Clear the event before reading: the next byte sets it again.
        UART_RXDRDY.write(0);
        UART_RXD.read() as u8
    }

    fn write_byte(&mut self, byte: u8) {
        UART_TXD.write(byte as u32);
        while UART_TXDRDY.read() == 0 {}
        UART_TXDRDY.write(0);
    }
}

pub struct Timer0(());

impl TickTimer for Timer0 {
    const BITS: u32 = 32;

    fn ticks(&mut self) -> u32 {
        TIMER_CAPTURE0.write(1);
        TIMER_CC0.read()
    }
}
