//! The words of a caught panic, for the background threads that survive one (the policy client's
//! worker, the RL learner) and report it instead of dying silently.

/// The text of a panic payload: `panic!` with a literal or with a formatted message.
pub(crate) fn panic_message(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| panic.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".into())
}
