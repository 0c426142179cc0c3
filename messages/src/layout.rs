//! Layout fingerprints of the wire types.
//!
//! iceoryx2 identifies a payload type only by its name, size and alignment: a struct whose
//! fields were reordered (same size) would open fine and be misread. Every wire type therefore
//! carries a 64-bit fingerprint computed at compile time from its field names, field types
//! (recursively) and order. The runtime stores it as a service attribute when it creates a
//! service and requires it when it opens one, so a stage built from another version of this
//! crate is refused with an error naming the service instead of reading garbage.

/// A plain-data type whose memory layout is described by a compile-time fingerprint.
pub trait Layout {
    /// Fingerprint of the layout: changes whenever a field name, type or order changes.
    const FINGERPRINT: u64;
}

const FNV_OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

/// FNV-1a hash of a string, usable in constants.
pub const fn fnv1a(s: &str) -> u64 {
    let bytes = s.as_bytes();
    let mut hash = FNV_OFFSET;
    let mut i = 0;
    while i < bytes.len() {
        hash ^= bytes[i] as u64;
        hash = hash.wrapping_mul(FNV_PRIME);
        i += 1;
    }
    hash
}

/// FNV-1a hash of bytes (checksums of state files).
pub fn fnv1a_bytes(bytes: &[u8]) -> u64 {
    let mut hash = FNV_OFFSET;
    for &b in bytes {
        hash ^= b as u64;
        hash = hash.wrapping_mul(FNV_PRIME);
    }
    hash
}

/// Combines a running fingerprint with the next component (order-sensitive).
pub const fn mix(acc: u64, next: u64) -> u64 {
    let mut hash = acc;
    let bytes = next.to_le_bytes();
    let mut i = 0;
    while i < 8 {
        hash ^= bytes[i] as u64;
        hash = hash.wrapping_mul(FNV_PRIME);
        i += 1;
    }
    hash
}

macro_rules! primitive_layout {
    ($($t:ty),*) => {
        $(impl Layout for $t {
            const FINGERPRINT: u64 = fnv1a(stringify!($t));
        })*
    };
}
primitive_layout!(u8, u16, u32, u64, i8, i16, i32, i64, f32, f64);

impl<T: Layout, const N: usize> Layout for [T; N] {
    const FINGERPRINT: u64 = mix(mix(fnv1a("array"), T::FINGERPRINT), N as u64);
}

/// Declares a wire type: `#[repr(C)]`, `Copy`, `ZeroCopySend` with a pinned, versioned
/// iceoryx2 type name, and a [`Layout`] fingerprint over its fields.
#[macro_export]
macro_rules! wire_type {
    (
        $(#[$meta:meta])*
        pub struct $name:ident as $type_name:literal {
            $( $(#[$fmeta:meta])* pub $field:ident : $ty:ty ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Debug, Clone, Copy, PartialEq, Default, iceoryx2::prelude::ZeroCopySend)]
        #[type_name($type_name)]
        pub struct $name {
            $( $(#[$fmeta])* pub $field : $ty ),*
        }

        impl $crate::layout::Layout for $name {
            const FINGERPRINT: u64 = {
                let mut acc = $crate::layout::fnv1a($type_name);
                $(
                    acc = $crate::layout::mix(acc, $crate::layout::fnv1a(stringify!($field)));
                    acc = $crate::layout::mix(acc, <$ty as $crate::layout::Layout>::FINGERPRINT);
                )*
                acc = $crate::layout::mix(acc, core::mem::size_of::<$name>() as u64);
                acc
            };
        }
    };
}

/// The bytes of a wire value (for the supervisor's state files; read back with
/// [`from_bytes`] by a build with the same fingerprint).
pub fn to_bytes<T: Layout + Copy>(value: &T) -> Vec<u8> {
    // SAFETY: `Layout` is implemented only for the primitive numbers, arrays of them and the
    // `#[repr(C)]` plain-data wire types of this crate (fields of those kinds, padding made
    // explicit and zero), so every byte of the value is initialised.
    unsafe { std::slice::from_raw_parts((value as *const T).cast::<u8>(), size_of::<T>()) }.to_vec()
}

/// A wire value from [`to_bytes`]; `None` when the length does not match.
pub fn from_bytes<T: Layout + Copy>(bytes: &[u8]) -> Option<T> {
    if bytes.len() != size_of::<T>() {
        return None;
    }
    // SAFETY: the length matches; every bit pattern is a valid value of the numbers the wire
    // types are made of, and `read_unaligned` does not need the slice to be aligned.
    Some(unsafe { std::ptr::read_unaligned(bytes.as_ptr().cast::<T>()) })
}
