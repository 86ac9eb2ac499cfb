//! The one builder style of the crate's settings (Clarabel.rs's): `Settings::builder()`
//! starts from the defaults, one setter per field, and `build()` validates.

/// Setters `fn field(self, v) -> Self` on `$builder`, a tuple struct around `$settings`.
macro_rules! setters {
    ($builder:ident, $settings:ident { $($name:ident : $ty:ty),* $(,)? }) => {
        impl $builder {
            $(
                #[doc = concat!(
                    "Sets [`", stringify!($settings), "::", stringify!($name), "`]."
                )]
                pub fn $name(mut self, v: $ty) -> Self {
                    self.0.$name = v;
                    self
                }
            )*
        }
    };
}

pub(crate) use setters;
