//! Monotonic time shared by all processes on the machine.

/// CLOCK_MONOTONIC in ns. The same clock in every process of the machine, so a timestamp
/// written by the driver can be subtracted from one read in another stage (latency).
pub fn mono_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists
    // on Linux, so the call cannot fail with valid arguments.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Whether SIGINT or SIGTERM has been received (iceoryx2's signal handler). Other signals,
/// like a SIGSTOP/SIGCONT pair, interrupt waits too, but are no reason to stop.
pub fn termination_requested() -> bool {
    iceoryx2_bb_posix::signal::SignalHandler::termination_requested()
}

#[cfg(test)]
mod tests {
    #[test]
    fn monotonic_does_not_go_backwards() {
        let a = super::mono_ns();
        let b = super::mono_ns();
        assert!(b >= a);
        assert!(a > 0);
    }
}
