//! `odisp ... | head`: when the reader of stdout goes away, end quietly as Unix tools do (exit
//! status 141, 128 + SIGPIPE) instead of panicking with "failed printing to stdout: Broken pipe".
//!
//! Rust ignores SIGPIPE, so a write to a closed pipe is an error, and `println!` turns that error
//! into a panic. Restoring the signal's default action would also kill odisp when an `ffmpeg`
//! child it writes frames to dies, where a clear error is wanted; so only that one panic is
//! caught, by a panic hook, and every other panic goes to the default hook.

/// The exit status of a process ended by SIGPIPE.
pub const EXIT_BROKEN_PIPE: i32 = 141;

/// Whether a panic message is `println!`'s on a closed stdout.
pub fn is_broken_stdout(message: &str) -> bool {
    message.contains("failed printing to stdout") && message.contains("Broken pipe")
}

/// Install the hook (once, at the start of `main`).
pub fn exit_quietly_on_broken_stdout() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied())
            .unwrap_or("");
        if is_broken_stdout(message) {
            std::process::exit(EXIT_BROKEN_PIPE);
        }
        default(info);
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_stdout_message_is_caught() {
        assert!(is_broken_stdout(
            "failed printing to stdout: Broken pipe (os error 32)"
        ));
        assert!(!is_broken_stdout(
            "failed printing to stdout: No space left on device"
        ));
        assert!(!is_broken_stdout("index out of bounds: Broken pipe"));
    }
}
