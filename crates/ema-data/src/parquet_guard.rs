//! The `parquet` crate panics on some malformed files instead of returning an error (negative
//! column offsets in a footer: "column start and length should not be negative"; a data page
//! that refers to a missing dictionary: "Decoder for dict should have been set"). Files are user
//! input, so every call that decodes one goes through [`decoding`], which turns such a panic
//! into an error message for the caller to attach to the file's name.

use std::panic::{AssertUnwindSafe, catch_unwind};

/// Runs `decode` (a call into the Parquet reader), returning the panic's message as an error if
/// the decoder panics. The reader that panicked must not be used again; callers drop it with the
/// error.
pub(crate) fn decoding<T>(decode: impl FnOnce() -> T) -> Result<T, String> {
    // Unwind safety: on a panic the caller abandons the reader, the only state `decode` touched.
    catch_unwind(AssertUnwindSafe(decode)).map_err(|payload| {
        let cause = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "no message".into());
        format!("malformed Parquet data (the decoder stopped: {cause})")
    })
}
