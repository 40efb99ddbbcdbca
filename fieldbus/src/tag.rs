//! Decoding of the reader's four data words into a tag identity: the seed's XOR-checked
//! frame and the ISO 11784 FDX-B 64-bit code (country code + national id → 15-digit number).

use crate::regmap::TagProfile;

/// A decoded tag.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DecodedTag {
    /// The identity (0 when the frame is empty).
    pub id: u64,
    /// The frame's check passed.
    pub check_ok: bool,
}

/// Fields of an ISO 11784 FDX-B code.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FdxB {
    /// Bit 63: animal application.
    pub animal: bool,
    /// Bit 48: a data block follows.
    pub data_block: bool,
    /// Bits 47..38: ISO 3166 numeric country code (or 900..=998 manufacturer code).
    pub country: u16,
    /// Bits 37..0: national identification code.
    pub national_id: u64,
}

const NATIONAL_BITS: u32 = 38;

impl FdxB {
    /// Splits the 64-bit code.
    pub fn from_code(code: u64) -> FdxB {
        FdxB {
            animal: code >> 63 & 1 == 1,
            data_block: code >> 48 & 1 == 1,
            country: ((code >> NATIONAL_BITS) & 0x3FF) as u16,
            national_id: code & ((1 << NATIONAL_BITS) - 1),
        }
    }

    /// Builds the 64-bit code (reserved bits 62..49 zero).
    pub fn to_code(&self) -> u64 {
        (u64::from(self.animal) << 63)
            | (u64::from(self.data_block) << 48)
            | (u64::from(self.country & 0x3FF) << NATIONAL_BITS)
            | (self.national_id & ((1 << NATIONAL_BITS) - 1))
    }

    /// The 15-digit number printed on ear tags: 3 digits of country, 12 of national id.
    pub fn number(&self) -> u64 {
        u64::from(self.country) * 1_000_000_000_000 + self.national_id
    }

    /// The animal tag that carries the 15-digit `number` (None when no code carries it: a
    /// country above 999 or a national id of 2^38 or more).
    pub fn from_number(number: u64) -> Option<FdxB> {
        let country = u16::try_from(number / 1_000_000_000_000).ok()?;
        let national_id = number % 1_000_000_000_000;
        (country <= 999 && national_id < 1 << NATIONAL_BITS).then_some(FdxB {
            animal: true,
            data_block: false,
            country,
            national_id,
        })
    }

    /// Country code in 1..=999 and a non-zero national id (2^38 − 1 < 10^12, so the number
    /// always has 15 digits with leading zeros).
    pub fn plausible(&self) -> bool {
        (1..=999).contains(&self.country) && self.national_id != 0
    }

    /// The four registers, most significant word first.
    pub fn to_words(&self) -> [u16; 4] {
        let c = self.to_code();
        [
            (c >> 48) as u16,
            (c >> 32) as u16,
            (c >> 16) as u16,
            c as u16,
        ]
    }
}

/// The four words as one 64-bit number, most significant first.
pub fn words_to_code(w: &[u16; 4]) -> u64 {
    (u64::from(w[0]) << 48) | (u64::from(w[1]) << 32) | (u64::from(w[2]) << 16) | u64::from(w[3])
}

/// The seed's check word for a frame.
pub fn seed_check_word(d0: u16) -> u16 {
    d0 ^ 0x55
}

/// Decodes the data words with a profile.
pub fn decode(profile: TagProfile, w: &[u16; 4]) -> DecodedTag {
    if w.iter().all(|&x| x == 0) {
        return DecodedTag {
            id: 0,
            check_ok: false,
        };
    }
    match profile {
        TagProfile::SeedXor => DecodedTag {
            id: (u64::from(w[0]) << 32) | (u64::from(w[1]) << 16) | u64::from(w[2]),
            check_ok: seed_check_word(w[0]) == w[3],
        },
        TagProfile::FdxB => {
            let f = FdxB::from_code(words_to_code(w));
            DecodedTag {
                id: f.number(),
                check_ok: f.plausible(),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_profile_checks_the_xor_word() {
        let good = [0x1234, 0x5678, 0x9ABC, 0x1234 ^ 0x55];
        let d = decode(TagProfile::SeedXor, &good);
        assert!(d.check_ok);
        assert_eq!(d.id, 0x1234_5678_9ABC);
        let mut bad = good;
        bad[3] ^= 1;
        assert!(!decode(TagProfile::SeedXor, &bad).check_ok);
        assert_eq!(
            decode(TagProfile::SeedXor, &[0; 4]),
            DecodedTag {
                id: 0,
                check_ok: false
            }
        );
    }

    #[test]
    fn fdx_b_gives_the_15_digit_number() {
        // 826 (United Kingdom), national id 000123456789 → "826000123456789".
        let f = FdxB {
            animal: true,
            data_block: false,
            country: 826,
            national_id: 123_456_789,
        };
        let d = decode(TagProfile::FdxB, &f.to_words());
        assert!(d.check_ok);
        assert_eq!(format!("{:015}", d.id), "826000123456789");
        assert_eq!(FdxB::from_code(f.to_code()), f);
        // The largest national id still fits the 12 digits.
        let max = FdxB {
            animal: false,
            data_block: true,
            country: 999,
            national_id: (1 << 38) - 1,
        };
        assert_eq!(
            decode(TagProfile::FdxB, &max.to_words()).id,
            999_274_877_906_943
        );
        // Country 0 is not a country.
        let none = FdxB { country: 0, ..f };
        assert!(!decode(TagProfile::FdxB, &none.to_words()).check_ok);
    }

    #[test]
    fn a_number_gives_the_tag_that_carries_it_if_any() {
        for n in [826_000_123_456_789, 999_274_877_906_943, 1_000_000_000_001] {
            let f = FdxB::from_number(n).unwrap();
            assert_eq!(f.number(), n);
            assert!(f.animal && f.plausible());
        }
        // A national id past its 38 bits, a country past 999.
        assert_eq!(FdxB::from_number(826_274_877_906_944), None);
        assert_eq!(FdxB::from_number(1_000_000_000_000_000), None);
        assert_eq!(FdxB::from_number(u64::MAX), None);
    }
}
