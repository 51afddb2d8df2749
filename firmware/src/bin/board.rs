//! STM32F405RG sensor-board binary.
//!
//! Build (from the workspace root; `.cargo/config.toml` files below the root are not
//! read, so the linker script is passed by `firmware/build.rs`):
//! ```text
//! cargo build -p firmware --release --target thumbv7em-none-eabihf --features board --bin board
//! cargo build -p firmware --release --target thumbv7em-none-eabihf --features board,hil --bin board
//! ```
//! The first is the real board (HSE 8 MHz → 168 MHz, sensors on SPI1/SPI2/I2C1); the
//! second is the hardware-in-the-loop image for QEMU `netduinoplus2` (HSI 16 MHz, device
//! models fed from USART2). Pin map: see `firmware/README.md`.
#![no_std]
#![no_main]

use panic_halt as _;

use cortex_m_rt::entry;
use stm32f4xx_hal::pac;
use stm32f4xx_hal::rcc::RccExt;

use uavnav_firmware::app::{AppConfig, FrameSink};

/// Polled USART on raw registers (8N1, no flow control). In QEMU the model holds
/// incoming bytes until `DR` is read, so polling loses nothing.
struct Uart {
    regs: &'static pac::usart1::RegisterBlock,
}

impl Uart {
    /// Configure a USART whose clock is enabled: `pclk_hz / baud` into BRR, UE|TE|RE.
    fn new(regs: &'static pac::usart1::RegisterBlock, pclk_hz: u32, baud: u32) -> Self {
        let div = (pclk_hz + baud / 2) / baud;
        // SAFETY: BRR takes any 16-bit divider; CR1 bits UE (13), TE (3), RE (2).
        regs.brr().write(|w| unsafe { w.bits(div as u16) });
        regs.cr1()
            .write(|w| unsafe { w.bits((1 << 13) | (1 << 3) | (1 << 2)) });
        Self { regs }
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            while self.regs.sr().read().bits() & (1 << 7) == 0 {}
            // SAFETY: DR takes a 9-bit data word.
            self.regs.dr().write(|w| unsafe { w.bits(b as u16) });
        }
    }
    /// A received byte is waiting (RXNE) or an overrun (ORE) needs clearing.
    #[cfg(feature = "hil")]
    fn rx_pending(&self) -> bool {
        self.regs.sr().read().bits() & ((1 << 5) | (1 << 3)) != 0
    }
    /// Raise the USART's interrupt line while a byte is waiting (RXNEIE, CR1 bit 5).
    #[cfg(feature = "hil")]
    fn listen_rx(&mut self) {
        // SAFETY: sets RXNEIE on top of UE | TE | RE.
        self.regs
            .cr1()
            .modify(|r, w| unsafe { w.bits(r.bits() | (1 << 5)) });
    }
    /// Stop raising the interrupt line for received bytes.
    #[cfg(feature = "hil")]
    fn unlisten_rx(&mut self) {
        // SAFETY: clears RXNEIE only.
        self.regs
            .cr1()
            .modify(|r, w| unsafe { w.bits(r.bits() & !(1 << 5)) });
    }
    fn try_read(&mut self) -> Option<u8> {
        let sr = self.regs.sr().read().bits();
        // RXNE (5) or overrun (3): reading DR after SR clears both.
        if sr & ((1 << 5) | (1 << 3)) != 0 {
            let d = self.regs.dr().read().bits() as u8;
            if sr & (1 << 5) != 0 {
                return Some(d);
            }
        }
        None
    }
}

impl FrameSink for Uart {
    fn send(&mut self, frame: &[u8; 16]) {
        self.write(frame);
    }
}

/// Enable the clocks of USART1 (APB2) and USART2 (APB1). Plain register writes: QEMU
/// does not model RCC, the writes are ignored there.
fn enable_uart_clocks(rcc: &pac::rcc::RegisterBlock) {
    rcc.apb2enr()
        .modify(|r, w| unsafe { w.bits(r.bits() | (1 << 4)) });
    rcc.apb1enr()
        .modify(|r, w| unsafe { w.bits(r.bits() | (1 << 17)) });
}

/// IBL baud rate.
const IBL_BAUD: u32 = 460_800;

/// The HIL board clock for real-time pacing: TIM2 as a 32-bit counter at 1 MHz, extended
/// to 64 bits (QEMU's `netduinoplus2` clocks its timers at 1 GHz whatever RCC says, hence
/// the prescaler of 1000), and SysTick pending every millisecond to wake the core while
/// it waits (masked by PRIMASK; a missed wake-up costs nothing, the time is TIM2's).
#[cfg(feature = "hil")]
struct HilClock {
    tim: &'static pac::tim2::RegisterBlock,
    syst: cortex_m::peripheral::SYST,
    high: u64,
    last: u32,
}

#[cfg(feature = "hil")]
impl HilClock {
    /// TIM2 input clock in QEMU, Hz.
    const QEMU_TIMER_HZ: u32 = 1_000_000_000;
    /// SysTick reload for 1 ms at QEMU's 168 MHz system clock.
    const SYST_RELOAD: u32 = 168_000 - 1;

    fn new(mut syst: cortex_m::peripheral::SYST) -> Self {
        use cortex_m::peripheral::syst::SystClkSource;
        let rcc = unsafe { &*pac::RCC::ptr() };
        rcc.apb1enr().modify(|r, w| unsafe { w.bits(r.bits() | 1) });
        let tim = unsafe { &*pac::TIM2::ptr() };
        // SAFETY: PSC and ARR take any value; EGR UG loads the prescaler; CR1 CEN.
        unsafe {
            tim.psc()
                .write(|w| w.bits(Self::QEMU_TIMER_HZ / 1_000_000 - 1));
            tim.arr().write(|w| w.bits(u32::MAX));
            tim.egr().write(|w| w.bits(1));
            tim.cr1().write(|w| w.bits(1));
        }
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(Self::SYST_RELOAD);
        syst.clear_current();
        syst.enable_counter();
        Self {
            tim,
            syst,
            high: 0,
            last: 0,
        }
    }
    /// Wake the core every millisecond (SysTick exception pending, masked by PRIMASK).
    fn wake_each_ms(&mut self, on: bool) {
        if on {
            self.syst.enable_interrupt();
        } else {
            self.syst.disable_interrupt();
        }
    }
    /// Board time, µs.
    fn now_us(&mut self) -> u64 {
        let c = self.tim.cnt().read().bits();
        if c < self.last {
            self.high += 1 << 32;
        }
        self.last = c;
        self.high | c as u64
    }
}

#[cfg(feature = "hil")]
#[entry]
fn main() -> ! {
    use uavnav_firmware::hil::{handle_record, hil_app, Decoder, HilStats};

    let dp = pac::Peripherals::take().unwrap();
    // HSI 16 MHz, no PLL: nothing waits on a ready flag (QEMU has no RCC model).
    let rcc = dp.RCC.freeze(stm32f4xx_hal::rcc::Config::hsi());
    let pclk = rcc.clocks.pclk1().raw();
    enable_uart_clocks(unsafe { &*pac::RCC::ptr() });
    // USART1 = IBL out (first QEMU -serial), USART2 = HIL records in (second -serial).
    let mut ibl = Uart::new(unsafe { &*pac::USART1::ptr() }, pclk, IBL_BAUD);
    let mut hil_in = Uart::new(unsafe { &*pac::USART2::ptr() }, pclk, IBL_BAUD);

    let cfg = AppConfig::default();
    let mut app = match hil_app(cfg, None) {
        Ok(a) => a,
        Err(_) => loop {
            cortex_m::asm::wfi();
        },
    };
    app.start(|_ms| {});
    let mut dec = Decoder::new();
    let mut stats = HilStats::default();
    let mut done = false;
    let Some(core) = cortex_m::Peripherals::take() else {
        loop {
            cortex_m::asm::wfi();
        }
    };
    let mut clock = HilClock::new(core.SYST);
    // Real-time pacing (a pace record turns it on): (first record time, board time then).
    let mut paced = false;
    let mut anchor: Option<(u64, u64)> = None;
    // Sleep while no byte is waiting instead of spinning on the status registers (in
    // QEMU a spinning core competes with the emulator's I/O thread, which delivers the
    // UART bytes). Both RXNE interrupts are enabled in the USARTs and the NVIC but masked
    // by PRIMASK: WFI wakes on a pending interrupt without an exception being taken
    // (ARMv7-M ARM B1.5.19); the pending bits are cleared before the next sleep, and the
    // status registers checked after clearing, so no byte is slept through.
    use cortex_m::peripheral::{NVIC, SCB};
    use pac::Interrupt;
    use uavnav_firmware::hil::Record;
    use uavnav_firmware::hil::{READY, READY_PERIOD_US};
    cortex_m::interrupt::disable();
    ibl.listen_rx();
    hil_in.listen_rx();
    // SAFETY: PRIMASK is set, unmasking cannot break a critical section.
    unsafe {
        NVIC::unmask(Interrupt::USART1);
        NVIC::unmask(Interrupt::USART2);
    }
    // Until the first record byte: announce READY on the HIL line every 100 ms (QEMU
    // drops bytes that arrive before UE | RE, so the feeder waits for it); SysTick wakes
    // the core for the announcements.
    let mut fed = false;
    let mut next_ready_us = 0u64;
    clock.wake_each_ms(true);
    loop {
        let mut idle = true;
        if !fed {
            let now = clock.now_us();
            if now >= next_ready_us {
                hil_in.write(&[READY]);
                next_ready_us = now + READY_PERIOD_US;
            }
        }
        // Calibration uploads from the computer on the IBL RX line.
        if let Some(b) = ibl.try_read() {
            app.ibl_rx(&[b], &mut ibl);
            idle = false;
        }
        if let Some(b) = hil_in.try_read() {
            idle = false;
            if !fed {
                fed = true;
                clock.wake_each_ms(false);
            }
            // After the end record, further bytes are read and dropped.
            if !done {
                if let Some(rec) = dec.push(b) {
                    if let Record::Pace { realtime } = rec {
                        paced = realtime;
                        anchor = None;
                        clock.wake_each_ms(realtime);
                    }
                    if let (true, Some(t)) = (paced, rec.t_us()) {
                        let now = clock.now_us();
                        let (t0, c0) = *anchor.get_or_insert((t, now));
                        let due = c0 + t.saturating_sub(t0);
                        if now < due {
                            // Hold this record (and the bytes behind it) until its time;
                            // keep answering the IBL line meanwhile.
                            hil_in.unlisten_rx();
                            while clock.now_us() < due {
                                if let Some(b) = ibl.try_read() {
                                    app.ibl_rx(&[b], &mut ibl);
                                    continue;
                                }
                                NVIC::unpend(Interrupt::USART1);
                                SCB::clear_pendst();
                                if !ibl.rx_pending() {
                                    cortex_m::asm::wfi();
                                }
                            }
                            hil_in.listen_rx();
                        }
                    }
                    if !handle_record(&mut app, &rec, &mut stats, &mut ibl) {
                        // End of the stream: a last status frame, then IBL RX only.
                        let _ = app.take_new_table();
                        done = true;
                    }
                }
            }
        }
        if idle {
            NVIC::unpend(Interrupt::USART1);
            NVIC::unpend(Interrupt::USART2);
            SCB::clear_pendst();
            if !ibl.rx_pending() && !hil_in.rx_pending() {
                cortex_m::asm::wfi();
            }
        }
    }
}

#[cfg(not(feature = "hil"))]
mod hw {
    //! The real board.
    use super::*;
    use core::cell::RefCell;
    use embedded_hal_bus::spi::{ExclusiveDevice, RefCellDevice};
    use stm32f4xx_hal::{
        gpio::Speed,
        i2c::{I2c, Mode as I2cMode},
        prelude::*,
        rcc::Config,
        spi::{Mode, Phase, Polarity, Spi},
    };
    use uavnav_firmware::app::{sensors, App};
    use uavnav_firmware::calib::TABLE_LEN;
    use uavnav_firmware::drivers::fxos8700;

    /// Calibration table sector (sector 11, 128 KiB at 0x080E_0000).
    const CAL_SECTOR: u8 = 11;
    const CAL_ADDR: usize = 0x080E_0000;

    /// The calibration image in flash, `None` if the sector is erased.
    fn flash_table() -> Option<&'static [u8]> {
        // SAFETY: the address is inside the on-chip flash of the STM32F405RG (1 MiB).
        let img = unsafe { core::slice::from_raw_parts(CAL_ADDR as *const u8, TABLE_LEN) };
        if img[..4] == [0xFF; 4] {
            None
        } else {
            Some(img)
        }
    }

    /// Erase the calibration sector and program `img` (RM0090 §3.6: unlock, SER + SNB,
    /// STRT, wait BSY; PG with 8-bit parallelism; lock).
    fn flash_store(flash: &pac::flash::RegisterBlock, img: &[u8; TABLE_LEN]) {
        let busy = || flash.sr().read().bits() & (1 << 16) != 0;
        unsafe {
            flash.keyr().write(|w| w.bits(0x4567_0123));
            flash.keyr().write(|w| w.bits(0xCDEF_89AB));
            while busy() {}
            flash
                .cr()
                .write(|w| w.bits((1 << 1) | ((CAL_SECTOR as u32) << 3)));
            flash.cr().modify(|r, w| w.bits(r.bits() | (1 << 16)));
            while busy() {}
            flash.cr().write(|w| w.bits(1)); // PG, PSIZE = x8
            for (i, b) in img.iter().enumerate() {
                core::ptr::write_volatile((CAL_ADDR + i) as *mut u8, *b);
                while busy() {}
            }
            flash.cr().write(|w| w.bits(1 << 31)); // LOCK
        }
    }

    /// TIM2 as the board clock: 1 MHz, 32-bit free-running, CH2 input capture on PA1
    /// for the GNSS PPS.
    struct Clock {
        tim: &'static pac::tim2::RegisterBlock,
        high: u64,
        last: u32,
    }

    impl Clock {
        fn new(timclk_hz: u32) -> Self {
            let rcc = unsafe { &*pac::RCC::ptr() };
            rcc.apb1enr().modify(|r, w| unsafe { w.bits(r.bits() | 1) });
            let tim = unsafe { &*pac::TIM2::ptr() };
            unsafe {
                tim.psc().write(|w| w.bits(timclk_hz / 1_000_000 - 1));
                tim.arr().write(|w| w.bits(u32::MAX));
                tim.ccmr1_input().write(|w| w.bits(0b01 << 8)); // CC2S = TI2
                tim.ccer().write(|w| w.bits(1 << 4)); // CC2E, rising edge
                tim.egr().write(|w| w.bits(1));
                tim.cr1().write(|w| w.bits(1));
            }
            Self {
                tim,
                high: 0,
                last: 0,
            }
        }
        fn extend(&mut self, c: u32) -> u64 {
            if c < self.last {
                self.high += 1 << 32;
            }
            self.last = c;
            self.high | c as u64
        }
        fn now_us(&mut self) -> u64 {
            let c = self.tim.cnt().read().bits();
            self.extend(c)
        }
        /// Time of a PPS edge captured since the last call.
        fn pps_us(&mut self) -> Option<u64> {
            if self.tim.sr().read().bits() & (1 << 2) == 0 {
                return None;
            }
            let c = self.tim.ccr2().read().bits(); // reading CCR2 clears CC2IF
            let now = self.now_us();
            // The capture is at most one wrap older than now.
            Some(now - (now as u32).wrapping_sub(c) as u64)
        }
    }

    pub fn run() -> ! {
        let dp = pac::Peripherals::take().unwrap();
        let mut rcc = dp.RCC.freeze(
            Config::hse(8.MHz())
                .sysclk(168.MHz())
                .pclk1(42.MHz())
                .pclk2(84.MHz()),
        );
        let clocks = rcc.clocks;
        let gpioa = dp.GPIOA.split(&mut rcc);
        let gpiob = dp.GPIOB.split(&mut rcc);
        let gpioc = dp.GPIOC.split(&mut rcc);

        // USART1 PA9/PA10 (IBL), USART2 PA2/PA3 (GNSS), alternate function 7.
        let _ = gpioa.pa9.into_alternate::<7>();
        let _ = gpioa.pa10.into_alternate::<7>();
        let _ = gpioa.pa2.into_alternate::<7>();
        let _ = gpioa.pa3.into_alternate::<7>();
        // PA1 = TIM2_CH2 (AF1): GNSS PPS.
        let _ = gpioa.pa1.into_alternate::<1>();
        enable_uart_clocks(unsafe { &*pac::RCC::ptr() });
        let mut ibl = Uart::new(
            unsafe { &*pac::USART1::ptr() },
            clocks.pclk2().raw(),
            IBL_BAUD,
        );
        let mut gnss = Uart::new(
            unsafe { &*pac::USART2::ptr() },
            clocks.pclk1().raw(),
            115_200,
        );

        // SPI1 (PA5 SCK, PA6 MISO, PA7 MOSI), mode 0, 4 MHz: the three ADXRS453,
        // chip selects PA4 (x), PC4 (y), PC5 (z).
        let mode0 = Mode {
            polarity: Polarity::IdleLow,
            phase: Phase::CaptureOnFirstTransition,
        };
        let spi1 = Spi::new(
            dp.SPI1,
            (
                Some(gpioa.pa5.into_alternate().speed(Speed::VeryHigh)),
                Some(gpioa.pa6.into_alternate()),
                Some(gpioa.pa7.into_alternate().speed(Speed::VeryHigh)),
            ),
            mode0,
            4.MHz(),
            &mut rcc,
        );
        let spi1 = RefCell::new(spi1);
        let mut csx = gpioa.pa4.into_push_pull_output().erase();
        let mut csy = gpioc.pc4.into_push_pull_output().erase();
        let mut csz = gpioc.pc5.into_push_pull_output().erase();
        csx.set_high();
        csy.set_high();
        csz.set_high();
        // Setting an STM32 pin cannot fail (error type Infallible).
        let Ok(gx) = RefCellDevice::new_no_delay(&spi1, csx);
        let Ok(gy) = RefCellDevice::new_no_delay(&spi1, csy);
        let Ok(gz) = RefCellDevice::new_no_delay(&spi1, csz);
        // SPI2 (PB13 SCK, PB14 MISO, PB15 MOSI), mode 0, 4 MHz: FXOS8700, CS PB12.
        let spi2 = Spi::new(
            dp.SPI2,
            (
                Some(gpiob.pb13.into_alternate().speed(Speed::VeryHigh)),
                Some(gpiob.pb14.into_alternate()),
                Some(gpiob.pb15.into_alternate().speed(Speed::VeryHigh)),
            ),
            mode0,
            4.MHz(),
            &mut rcc,
        );
        let mut cs_a = gpiob.pb12.into_push_pull_output();
        cs_a.set_high();
        let Ok(fx) = ExclusiveDevice::new_no_delay(spi2, cs_a);
        // I2C1 (PB6 SCL, PB7 SDA), 400 kHz: HSC at 0x28.
        let i2c = I2c::new(
            dp.I2C1,
            (gpiob.pb6, gpiob.pb7),
            I2cMode::fast(400.kHz(), stm32f4xx_hal::i2c::DutyCycle::Ratio2to1),
            &mut rcc,
        );

        let mut clock = Clock::new(clocks.timclk1().raw());
        let cfg = AppConfig::default();
        let s = sensors([gx, gy, gz], fx, i2c, fxos8700::Config::default());
        let mut app = match App::new(s, cfg, flash_table()) {
            Ok(a) => a,
            Err(_) => panic!(),
        };
        let mut delay = cortex_m::delay::Delay::new(
            unsafe { cortex_m::Peripherals::steal() }.SYST,
            clocks.hclk().raw(),
        );
        app.start(|ms| delay.delay_ms(ms));
        // u-blox receiver: UBX only at 115 200 baud, 5 Hz, NAV-PVT every epoch.
        for m in uavnav_firmware::gnss::receiver_config(5, 115_200) {
            gnss.write(&m);
        }

        let tick_us = 1_000_000 / cfg.pipeline.input_rate_hz as u64;
        let mut next = clock.now_us() + tick_us;
        let mut ticks: u64 = 0;
        loop {
            let now = clock.now_us();
            if now >= next {
                next += tick_us;
                ticks += 1;
                app.imu_tick(now, &mut ibl);
                // HSC: 50 Hz.
                if ticks % (cfg.pipeline.input_rate_hz as u64 / 50) == 0 {
                    app.baro_tick(now, &mut ibl);
                }
            }
            if let Some(t) = clock.pps_us() {
                app.pps(t, &mut ibl);
            }
            // GNSS receiver bytes, stamped on arrival.
            if let Some(b) = gnss.try_read() {
                app.gnss_bytes(clock.now_us(), &[b], &mut ibl);
            }
            if let Some(b) = ibl.try_read() {
                app.ibl_rx(&[b], &mut ibl);
            }
            if let Some(img) = app.take_new_table() {
                flash_store(unsafe { &*pac::FLASH::ptr() }, &img);
            }
        }
    }
}

#[cfg(not(feature = "hil"))]
#[entry]
fn main() -> ! {
    hw::run()
}
