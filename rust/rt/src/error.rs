//! The runtime's one error type: a code, no payload, so it crosses the C ABI as an integer.

/// Why a call was refused. The C ABI returns [`Error::code`] (negative); 0 is success.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Error {
    /// A null pointer where the call needs an object.
    NullPointer,
    /// A call on a state that `init` has not (successfully) set up.
    NotInitialised,
    /// A setting outside its documented range; the field is named.
    Setting(&'static str),
    /// A non-finite or out-of-range argument of a call (for example a NaN start speed).
    Argument(&'static str),
    /// The model blob is not in the runtime's format (magic number or version).
    ModelFormat,
    /// The model's architecture is malformed or its weight count does not match it.
    ModelShape,
    /// The model's CRC-32 does not match its contents.
    ModelChecksum,
    /// The model needs more state than the runtime's fixed buffers hold (`MAX_*` constants).
    ModelTooLarge,
    /// The model's input window does not fit the ring buffer.
    WindowTooLong,
}

impl Error {
    /// The C ABI's code for this error (`LVAD_RT_E_*` in the header).
    #[must_use]
    pub fn code(self) -> i32 {
        match self {
            Error::NullPointer => -1,
            Error::NotInitialised => -2,
            Error::Setting(_) => -3,
            Error::Argument(_) => -4,
            Error::ModelFormat => -5,
            Error::ModelShape => -6,
            Error::ModelChecksum => -7,
            Error::ModelTooLarge => -8,
            Error::WindowTooLong => -9,
        }
    }

    /// What the code means, for logs.
    #[must_use]
    pub fn message(self) -> &'static str {
        match self {
            Error::NullPointer => "null pointer",
            Error::NotInitialised => "state not initialised",
            Error::Setting(f) | Error::Argument(f) => f,
            Error::ModelFormat => "model blob: not the runtime's format or version",
            Error::ModelShape => "model blob: architecture or weight count does not match",
            Error::ModelChecksum => "model blob: CRC-32 mismatch",
            Error::ModelTooLarge => "model blob: larger than the runtime's fixed buffers",
            Error::WindowTooLong => "model blob: input window longer than the ring buffer allows",
        }
    }
}

pub type Result<T> = core::result::Result<T, Error>;
