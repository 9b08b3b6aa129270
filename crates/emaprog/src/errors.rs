//! Errors as a person reads them: one line, the error and each of its causes once.

/// The error and its causes joined by ": ", each cause once: errors that already print their
/// source (`I/O error on FILE: No such file…`) would otherwise show it twice.
pub fn error_chain(error: &(dyn std::error::Error + 'static)) -> String {
    let mut text = String::new();
    for cause in std::iter::successors(Some(error), |e| e.source()) {
        let cause = cause.to_string();
        if text.ends_with(&cause) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&cause);
    }
    text
}
