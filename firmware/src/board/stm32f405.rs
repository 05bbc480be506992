//! STM32F405 (Cortex-M4F, 1 MB flash, 128 KB SRAM + 64 KB CCM; QEMU `netduinoplus2`).
//! USART1 on PA9 (TX) / PA10 (RX) at 115200 8N1; the core runs from the 16 MHz HSI it boots
//! on (no PLL set-up: the policy needs no more). Timing uses SysTick on the core clock.
//! Register addresses: RM0090 (STM32F405/415 reference manual).

use cortex_m::peripheral::{SYST, syst::SystClkSource};

use super::{Reg, SerialPort, TickTimer};

pub const NAME: &str = "stm32f405";
pub const CPU: &str = "cortex-m4f";

const RCC: usize = 0x4002_3800;
const RCC_AHB1ENR: Reg = Reg(RCC + 0x30);
const RCC_APB2ENR: Reg = Reg(RCC + 0x44);
const GPIOAEN: u32 = 1 << 0;
const USART1EN: u32 = 1 << 4;

const GPIOA: usize = 0x4002_0000;
const GPIOA_MODER: Reg = Reg(GPIOA + 0x00);
const GPIOA_AFRH: Reg = Reg(GPIOA + 0x24);
const MODER_ALTERNATE: u32 = 0b10;
const AF7_USART1: u32 = 7;
const TX_PIN: u32 = 9;
const RX_PIN: u32 = 10;

const USART1: usize = 0x4001_1000;
const USART_SR: Reg = Reg(USART1 + 0x00);
const USART_DR: Reg = Reg(USART1 + 0x04);
const USART_BRR: Reg = Reg(USART1 + 0x08);
const USART_CR1: Reg = Reg(USART1 + 0x0C);
const SR_RXNE: u32 = 1 << 5;
const SR_TXE: u32 = 1 << 7;
const CR1_UE: u32 = 1 << 13;
const CR1_TE: u32 = 1 << 3;
const CR1_RE: u32 = 1 << 2;
/// 16 MHz / (16 x 115200) = 8.68: mantissa 8, fraction 11/16.
const BRR_115200_AT_16MHZ: u32 = (8 << 4) | 11;

pub struct Board {
    pub serial: Usart1,
    pub timer: SysTick,
}

pub fn init() -> Board {
    // `init` runs once, from `main`, before anything else touches the core peripherals.
    let core = cortex_m::Peripherals::take().unwrap_or_else(|| unsafe { cortex_m::Peripherals::steal() });
    RCC_AHB1ENR.modify(|v| v | GPIOAEN);
    RCC_APB2ENR.modify(|v| v | USART1EN);
    GPIOA_MODER.modify(|v| {
        let cleared = v & !(0b11 << (2 * TX_PIN)) & !(0b11 << (2 * RX_PIN));
        cleared | MODER_ALTERNATE << (2 * TX_PIN) | MODER_ALTERNATE << (2 * RX_PIN)
    });
    GPIOA_AFRH.modify(|v| {
        let (tx, rx) = (4 * (TX_PIN - 8), 4 * (RX_PIN - 8));
        (v & !(0xF << tx) & !(0xF << rx)) | AF7_USART1 << tx | AF7_USART1 << rx
    });
    USART_BRR.write(BRR_115200_AT_16MHZ);
    USART_CR1.write(CR1_UE | CR1_TE | CR1_RE);

    let mut syst = core.SYST;
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(SYST_MAX);
    syst.clear_current();
    syst.enable_counter();
    Board { serial: Usart1(()), timer: SysTick(syst) }
}

pub struct Usart1(());

impl SerialPort for Usart1 {
    fn read_byte(&mut self) -> u8 {
        while USART_SR.read() & SR_RXNE == 0 {}
        USART_DR.read() as u8
    }

    fn write_byte(&mut self, byte: u8) {
        while USART_SR.read() & SR_TXE == 0 {}
        USART_DR.write(byte as u32);
    }
}

const SYST_MAX: u32 = (1 << 24) - 1;

/// SysTick counts down from its reload value; `ticks` turns it into an up-counter.
pub struct SysTick(#[allow(dead_code)] SYST);

impl TickTimer for SysTick {
    const BITS: u32 = 24;

    fn ticks(&mut self) -> u32 {
        SYST_MAX - SYST::get_current()
    }
}
