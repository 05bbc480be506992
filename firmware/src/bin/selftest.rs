//! Self-test: replays the embedded golden file through the policy, compares every action and
//! Q-value with the host's, measures instructions per decision and the stack high-water mark,
//! reports over semihosting and exits QEMU with status 0 only if everything matched.
#![no_std]
#![no_main]

use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use crawler_firmware::board::{self, CPU, NAME};
use crawler_firmware::embedded::{self, GOLDEN_ORIGIN, PRECISION, TARGET, WEIGHTS_ORIGIN};
use crawler_firmware::measure::{InstructionCounter, stack_high_water_bytes};
use policy_core::golden::Golden;
use policy_core::{N_ACTIONS, Policy, STACK_LEN};

/// Mismatching steps printed in full; the rest are only counted.
const PRINTED_MISMATCHES: u32 = 5;

fn fail(what: &dyn core::fmt::Display) -> ! {
    hprintln!("SELFTEST FAILED: {}", what);
    debug::exit(debug::EXIT_FAILURE);
    loop {}
}

#[entry]
fn main() -> ! {
    let board = board::init();
    hprintln!("crawler firmware self-test: board {} ({}), {} weights: {}", NAME, CPU, PRECISION, WEIGHTS_ORIGIN);
    hprintln!("golden file: {}", GOLDEN_ORIGIN);
    let mut policy = Policy::<STACK_LEN>::from_bytes(embedded::weights()).unwrap_or_else(|e| fail(&e));
    let golden = Golden::from_bytes(embedded::golden()).unwrap_or_else(|e| fail(&e));
    golden.check_weights(embedded::weights()).unwrap_or_else(|e| fail(&e));
    let mut counter = InstructionCounter::calibrate(board.timer);

    let (mut steps, mut mismatches, mut q_mismatches) = (0u32, 0u32, 0u32);
    // Over the steps that ran the network (a rejected observation skips it).
    let (mut forwards, mut total, mut min, mut max) = (0u64, 0u64, u64::MAX, 0u64);
    for step in golden.steps() {
        if step.episode_start {
            policy.reset();
        }
        let rejected_before = policy.rejected_observations();
        let (action, instructions) = counter.count(|| policy.act(&step.observation));
        if policy.rejected_observations() == rejected_before {
            forwards += 1;
            total += instructions;
            min = min.min(instructions);
            max = max.max(instructions);
        }
        let q = policy.network().q_values(policy.stack().input()).unwrap_or([f32::NAN; N_ACTIONS]);
        let q_equal = q.iter().zip(&step.q_values).all(|(a, b)| a.to_bits() == b.to_bits());
        if action != step.action || !q_equal {
            if mismatches + q_mismatches < PRINTED_MISMATCHES {
                hprintln!("step {}: firmware {:?} q {:?}", steps, action, q);
                hprintln!("step {}: host     {:?} q {:?}", steps, step.action, step.q_values);
            }
            if action != step.action {
                mismatches += 1;
            } else {
                q_mismatches += 1;
            }
        }
        steps += 1;
    }
    let mean = if forwards > 0 { total / forwards } else { 0 };
    hprintln!(
        "SELFTEST board={} target={} precision={} golden_steps={} golden_mismatches={} q_mismatches={} \
         rejected_observations={} instructions_per_inference={} instructions_min={} instructions_max={} \
         milli_instructions_per_tick={} stack_bytes={}",
        NAME,
        TARGET,
        PRECISION,
        steps,
        mismatches,
        q_mismatches,
        policy.rejected_observations(),
        mean,
        min,
        max,
        counter.milli_instructions_per_tick(),
        stack_high_water_bytes()
    );
    if steps == 0 || steps != golden.header().steps {
        fail(&"the golden file replayed no steps or fewer than its header declares");
    }
    if mismatches > 0 || q_mismatches > 0 {
        fail(&"the firmware disagrees with the host");
    }
    hprintln!("SELFTEST PASSED");
    debug::exit(debug::EXIT_SUCCESS);
    loop {}
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    fail(&info.message())
}
