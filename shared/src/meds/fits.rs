//! A small, panic-free layer over cfitsio (`fitsio::sys`) with exactly what MEDS needs.
//!
//! The high-level `fitsio` crate panics on some malformed headers (unknown `TFORM` codes,
//! unknown `BITPIX`), so the reader talks to cfitsio directly: every call checks the cfitsio
//! status and returns the cfitsio message as an `Err(String)`; the caller adds file, HDU and
//! row. Column reads go in bounded blocks so that a corrupt `NAXIS2` cannot make us allocate
//! more than the file actually holds (cfitsio reports end-of-file first).

use fitsio::sys;
use std::ffi::{CStr, CString};
use std::os::raw::{c_char, c_int, c_long, c_void};
use std::path::Path;

/// cfitsio status "HDU not found by name".
const BAD_HDU_NUM: c_int = 301;
/// cfitsio status "column not found".
const COL_NOT_FOUND: c_int = 219;
/// Elements read per cfitsio call when reading whole numeric columns.
const ELEM_BLOCK: i64 = 1 << 16;
/// Characters read per cfitsio call when reading string columns.
const CHAR_BLOCK: i64 = 1 << 20;

/// One open FITS file (read-only or being written).
pub(crate) struct Fits {
    ptr: *mut sys::fitsfile,
}

// SAFETY: a cfitsio handle may be used from any thread as long as only one thread uses it at a
// time (cfitsio is built reentrant by fitsio-src); `MedsFile` keeps it behind a `Mutex`.
unsafe impl Send for Fits {}

impl Drop for Fits {
    fn drop(&mut self) {
        let mut status = 0;
        // SAFETY: `ptr` came from ffopen/ffinit and is closed exactly once here.
        unsafe {
            sys::ffclos(self.ptr, &mut status);
        }
    }
}

/// The cfitsio message for `status`, and clears cfitsio's message stack.
fn status_message(status: c_int) -> String {
    let mut buf = [0 as c_char; 96];
    // SAFETY: ffgerr writes at most 31 characters plus NUL.
    unsafe { sys::ffgerr(status, buf.as_mut_ptr()) };
    let text = unsafe { CStr::from_ptr(buf.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    let mut detail = String::new();
    // SAFETY: ffgmsg writes at most 80 characters plus NUL; returns 0 when the stack is empty.
    let mut m = [0 as c_char; 96];
    if unsafe { sys::ffgmsg(m.as_mut_ptr()) } != 0 {
        detail = unsafe { CStr::from_ptr(m.as_ptr()) }
            .to_string_lossy()
            .trim()
            .to_string();
    }
    unsafe { sys::ffcmsg() };
    if detail.is_empty() || detail == text {
        format!("cfitsio status {status}: {text}")
    } else {
        format!("cfitsio status {status}: {text} ({detail})")
    }
}

fn check(status: c_int) -> Result<(), String> {
    if status == 0 {
        Ok(())
    } else {
        Err(status_message(status))
    }
}

fn cstring(s: &str) -> Result<CString, String> {
    CString::new(s).map_err(|_| format!("name {s:?} contains a NUL byte"))
}

/// A column of the current table HDU.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Column {
    /// 1-offset column number.
    pub num: c_int,
    /// cfitsio (equivalent) type code, e.g. 82 = double, 81 = 64-bit integer, 16 = string.
    pub typecode: c_int,
    /// Elements per row (characters for strings).
    pub repeat: i64,
}

impl Column {
    /// Whether the column holds strings.
    pub fn is_string(&self) -> bool {
        self.typecode.abs() == sys::TSTRING as c_int
    }
}

impl Fits {
    /// Opens a file read-only; cfitsio handles `.gz` (decompressed in memory) and
    /// tile-compressed image HDUs transparently.
    pub fn open(path: &Path) -> Result<Self, String> {
        let name = path
            .to_str()
            .ok_or_else(|| "path is not valid UTF-8".to_string())?;
        // Square brackets would be parsed as cfitsio's extended filename syntax.
        if name.contains('[') {
            return Err("path contains '[' (cfitsio extended syntax is not supported)".into());
        }
        let c = cstring(name)?;
        let mut ptr = std::ptr::null_mut();
        let mut status = 0;
        // SAFETY: valid C string and out-pointers.
        unsafe { sys::ffopen(&mut ptr, c.as_ptr(), sys::READONLY as c_int, &mut status) };
        if status != 0 || ptr.is_null() {
            if !ptr.is_null() {
                let mut s2 = 0;
                unsafe { sys::ffclos(ptr, &mut s2) };
            }
            return Err(status_message(status));
        }
        Ok(Self { ptr })
    }

    /// Creates a new file (which must not exist) with an empty primary HDU.
    pub fn create(path: &Path) -> Result<Self, String> {
        let name = path
            .to_str()
            .ok_or_else(|| "path is not valid UTF-8".to_string())?;
        let c = cstring(name)?;
        let mut ptr = std::ptr::null_mut();
        let mut status = 0;
        // SAFETY: valid C string and out-pointers.
        unsafe { sys::ffinit(&mut ptr, c.as_ptr(), &mut status) };
        if status != 0 || ptr.is_null() {
            return Err(status_message(status));
        }
        let f = Self { ptr };
        let mut status = 0;
        let mut naxes: [c_long; 1] = [0];
        // SAFETY: an empty 8-bit primary image.
        unsafe { sys::ffcrim(f.ptr, 8, 0, naxes.as_mut_ptr(), &mut status) };
        check(status)?;
        Ok(f)
    }

    /// Moves to the HDU whose EXTNAME is `name` (case-insensitive). `Ok(false)` if absent.
    pub fn move_to(&mut self, name: &str) -> Result<bool, String> {
        let c = cstring(name)?;
        let mut status = 0;
        // SAFETY: cfitsio does not write through the name pointer.
        unsafe {
            sys::ffmnhd(
                self.ptr,
                sys::ANY_HDU,
                c.as_ptr() as *mut c_char,
                0,
                &mut status,
            )
        };
        match status {
            0 => Ok(true),
            BAD_HDU_NUM => {
                unsafe { sys::ffcmsg() };
                Ok(false)
            }
            s => Err(status_message(s)),
        }
    }

    /// 1-offset number of the current HDU.
    pub fn hdu_num(&mut self) -> c_int {
        let mut n = 0;
        unsafe { sys::ffghdn(self.ptr, &mut n) };
        n
    }

    /// Moves to the 1-offset HDU `num` (a no-op when it is current).
    pub fn move_abs(&mut self, num: c_int) -> Result<(), String> {
        let mut status = 0;
        let mut t = 0;
        unsafe { sys::ffmahd(self.ptr, num, &mut t, &mut status) };
        check(status)
    }

    /// Type of the current HDU: 0 image, 1 ASCII table, 2 binary table.
    pub fn hdu_type(&mut self) -> Result<c_int, String> {
        let mut t = 0;
        let mut status = 0;
        unsafe { sys::ffghdt(self.ptr, &mut t, &mut status) };
        check(status).map(|_| t)
    }

    /// (number of pixels, BITPIX equivalent type) of the current image HDU.
    pub fn image_len(&mut self) -> Result<(i64, c_int), String> {
        let mut status = 0;
        let mut naxis = 0;
        let mut bitpix = 0;
        unsafe {
            sys::ffgidm(self.ptr, &mut naxis, &mut status);
            sys::ffgiet(self.ptr, &mut bitpix, &mut status);
        }
        check(status)?;
        if !(0..=9).contains(&naxis) {
            return Err(format!("NAXIS = {naxis} out of range"));
        }
        let mut axes = [0i64; 9];
        unsafe { sys::ffgiszll(self.ptr, naxis, axes.as_mut_ptr(), &mut status) };
        check(status)?;
        let mut n: i64 = if naxis == 0 { 0 } else { 1 };
        for &a in &axes[..naxis as usize] {
            if a < 0 {
                return Err(format!("negative axis length {a}"));
            }
            n = n.checked_mul(a).ok_or("image size overflows")?;
        }
        Ok((n, bitpix))
    }

    /// Number of rows of the current table HDU.
    pub fn nrows(&mut self) -> Result<i64, String> {
        let mut n = 0;
        let mut status = 0;
        unsafe { sys::ffgnrwll(self.ptr, &mut n, &mut status) };
        check(status)?;
        if n < 0 {
            return Err(format!("NAXIS2 = {n}"));
        }
        Ok(n)
    }

    /// The column `name` of the current table (case-insensitive, exact), or `None`.
    pub fn column(&mut self, name: &str) -> Result<Option<Column>, String> {
        if name.contains(['*', '?', '#']) {
            return Err(format!("column name {name:?} contains a wildcard"));
        }
        let c = cstring(name)?;
        let mut num = 0;
        let mut status = 0;
        unsafe {
            sys::ffgcno(
                self.ptr,
                sys::CASEINSEN as c_int,
                c.as_ptr() as *mut c_char,
                &mut num,
                &mut status,
            )
        };
        if status == COL_NOT_FOUND {
            unsafe { sys::ffcmsg() };
            return Ok(None);
        }
        check(status)?;
        let (mut typecode, mut repeat, mut width) = (0, 0i64, 0i64);
        unsafe {
            sys::ffeqtyll(
                self.ptr,
                num,
                &mut typecode,
                &mut repeat,
                &mut width,
                &mut status,
            )
        };
        check(status)?;
        if repeat < 0 || width < 0 {
            return Err(format!("column {name:?}: repeat {repeat}, width {width}"));
        }
        Ok(Some(Column {
            num,
            typecode,
            repeat,
        }))
    }

    /// The TTYPE names of the current table's columns.
    pub fn column_names(&mut self) -> Result<Vec<String>, String> {
        let mut ncols = 0;
        let mut status = 0;
        unsafe { sys::ffgncl(self.ptr, &mut ncols, &mut status) };
        check(status)?;
        let mut out = Vec::new();
        for i in 1..=ncols.clamp(0, 999) {
            let key = cstring(&format!("TTYPE{i}"))?;
            let mut buf = [0 as c_char; 96];
            let mut status = 0;
            unsafe {
                sys::ffgkys(
                    self.ptr,
                    key.as_ptr(),
                    buf.as_mut_ptr(),
                    std::ptr::null_mut(),
                    &mut status,
                )
            };
            if status != 0 {
                unsafe { sys::ffcmsg() };
                continue;
            }
            let s = unsafe { CStr::from_ptr(buf.as_ptr()) };
            out.push(s.to_string_lossy().trim().to_string());
        }
        Ok(out)
    }

    /// Reads a whole numeric column as `f64` (`nrows × repeat` values, row-major).
    pub fn read_col_f64(&mut self, col: &Column, nrows: i64) -> Result<Vec<f64>, String> {
        self.read_col_blocks(
            col,
            nrows,
            |f, row, elem, nelem, out: &mut [f64], status| {
                let mut anynul = 0;
                unsafe {
                    sys::ffgcvd(
                        f,
                        col.num,
                        row,
                        elem,
                        nelem,
                        f64::NAN,
                        out.as_mut_ptr(),
                        &mut anynul,
                        status,
                    )
                };
            },
        )
    }

    /// Reads a whole numeric column as `i64` (`nrows × repeat` values, row-major).
    pub fn read_col_i64(&mut self, col: &Column, nrows: i64) -> Result<Vec<i64>, String> {
        self.read_col_blocks(
            col,
            nrows,
            |f, row, elem, nelem, out: &mut [i64], status| {
                let mut anynul = 0;
                unsafe {
                    sys::ffgcvjj(
                        f,
                        col.num,
                        row,
                        elem,
                        nelem,
                        0,
                        out.as_mut_ptr(),
                        &mut anynul,
                        status,
                    )
                };
            },
        )
    }

    /// Reads `nrows × repeat` elements in blocks of at most [`ELEM_BLOCK`] (blocks may span
    /// rows), so memory grows only as data is actually read.
    fn read_col_blocks<T: Copy + Default>(
        &mut self,
        col: &Column,
        nrows: i64,
        read: impl Fn(*mut sys::fitsfile, i64, i64, i64, &mut [T], &mut c_int),
    ) -> Result<Vec<T>, String> {
        if col.is_string() {
            return Err("is a string column, expected numbers".into());
        }
        let repeat = col.repeat.max(0);
        let total = nrows.checked_mul(repeat).ok_or("column size overflows")?;
        let mut out: Vec<T> = Vec::new();
        let mut done = 0i64;
        while done < total {
            let n = ELEM_BLOCK.min(total - done);
            let start = out.len();
            out.resize(start + n as usize, T::default());
            let mut status = 0;
            // 1-offset row and element of the flattened element `done`.
            let (row, elem) = (done / repeat + 1, done % repeat + 1);
            read(self.ptr, row, elem, n, &mut out[start..], &mut status);
            check(status)?;
            done += n;
        }
        Ok(out)
    }

    /// Reads a whole string column (one string per row, trailing blanks removed).
    pub fn read_col_str(&mut self, col: &Column, nrows: i64) -> Result<Vec<String>, String> {
        if !col.is_string() {
            return Err("is not a string column".into());
        }
        let width = col.repeat.clamp(1, 1 << 16) as usize;
        let mut out = Vec::new();
        let mut bufs: Vec<Vec<c_char>> = Vec::new();
        let mut row = 0i64;
        while row < nrows {
            let rows_per_block = (CHAR_BLOCK / (width as i64 + 1)).max(1);
            let n = rows_per_block.min(nrows - row) as usize;
            bufs.resize_with(n, || vec![0 as c_char; width + 1]);
            let mut ptrs: Vec<*mut c_char> = bufs.iter_mut().map(|b| b.as_mut_ptr()).collect();
            let mut status = 0;
            let mut anynul = 0;
            let mut nul = [0 as c_char; 1];
            unsafe {
                sys::ffgcvs(
                    self.ptr,
                    col.num,
                    row + 1,
                    1,
                    n as i64,
                    nul.as_mut_ptr(),
                    ptrs.as_mut_ptr(),
                    &mut anynul,
                    &mut status,
                )
            };
            check(status)?;
            for b in &bufs[..n] {
                let s = unsafe { CStr::from_ptr(b.as_ptr()) };
                out.push(s.to_string_lossy().trim_end().to_string());
            }
            row += n as i64;
        }
        Ok(out)
    }

    /// Reads `n` pixels of the current image HDU from zero-offset element `first`, as `f64`.
    pub fn read_pix_f64(&mut self, first: i64, n: usize) -> Result<Vec<f64>, String> {
        let mut out = vec![0.0f64; n];
        let mut status = 0;
        let mut anynul = 0;
        unsafe {
            sys::ffgpvd(
                self.ptr,
                1,
                first + 1,
                n as i64,
                f64::NAN,
                out.as_mut_ptr(),
                &mut anynul,
                &mut status,
            )
        };
        check(status).map(|_| out)
    }

    // ----- writing -----

    /// Appends a binary table `extname` with `nrows` rows; `cols` are (TTYPE, TFORM) pairs.
    pub fn create_table(
        &mut self,
        extname: &str,
        cols: &[(String, String)],
        nrows: i64,
    ) -> Result<(), String> {
        let names: Vec<CString> = cols
            .iter()
            .map(|c| cstring(&c.0))
            .collect::<Result<_, _>>()?;
        let forms: Vec<CString> = cols
            .iter()
            .map(|c| cstring(&c.1))
            .collect::<Result<_, _>>()?;
        let mut np: Vec<*mut c_char> = names.iter().map(|c| c.as_ptr() as *mut c_char).collect();
        let mut fp: Vec<*mut c_char> = forms.iter().map(|c| c.as_ptr() as *mut c_char).collect();
        let ext = cstring(extname)?;
        let mut status = 0;
        unsafe {
            sys::ffcrtb(
                self.ptr,
                sys::BINARY_TBL as c_int,
                nrows,
                cols.len() as c_int,
                np.as_mut_ptr(),
                fp.as_mut_ptr(),
                std::ptr::null_mut(),
                ext.as_ptr(),
                &mut status,
            )
        };
        check(status)
    }

    /// Writes `data` (row-major, `nrows × repeat`) into 1-offset column `colnum`.
    pub fn write_col_f64(&mut self, colnum: c_int, data: &[f64]) -> Result<(), String> {
        self.write_col_raw(
            colnum,
            sys::TDOUBLE as c_int,
            data.as_ptr() as *mut c_void,
            data.len(),
        )
    }

    /// Writes `data` (row-major, `nrows × repeat`) into 1-offset column `colnum`.
    pub fn write_col_i64(&mut self, colnum: c_int, data: &[i64]) -> Result<(), String> {
        self.write_col_raw(
            colnum,
            sys::TLONGLONG as c_int,
            data.as_ptr() as *mut c_void,
            data.len(),
        )
    }

    fn write_col_raw(
        &mut self,
        colnum: c_int,
        dtype: c_int,
        data: *mut c_void,
        n: usize,
    ) -> Result<(), String> {
        if n == 0 {
            return Ok(());
        }
        let mut status = 0;
        // SAFETY: cfitsio reads `n` elements of `dtype` from `data` and does not write to it.
        unsafe { sys::ffpcl(self.ptr, dtype, colnum, 1, 1, n as i64, data, &mut status) };
        check(status)
    }

    /// Writes one string per row into 1-offset column `colnum`.
    pub fn write_col_str(&mut self, colnum: c_int, data: &[String]) -> Result<(), String> {
        if data.is_empty() {
            return Ok(());
        }
        let cs: Vec<CString> = data.iter().map(|s| cstring(s)).collect::<Result<_, _>>()?;
        let mut ptrs: Vec<*mut c_char> = cs.iter().map(|c| c.as_ptr() as *mut c_char).collect();
        let mut status = 0;
        unsafe {
            sys::ffpcl(
                self.ptr,
                sys::TSTRING as c_int,
                colnum,
                1,
                1,
                ptrs.len() as i64,
                ptrs.as_mut_ptr() as *mut c_void,
                &mut status,
            )
        };
        check(status)
    }

    /// Asks cfitsio to tile-compress the image HDUs created from now on (lossless GZIP_2,
    /// no quantisation of floats; tiles of `tile` pixels), or to stop compressing.
    pub fn set_compression(&mut self, tile: Option<i64>) -> Result<(), String> {
        let mut status = 0;
        match tile {
            Some(t) => unsafe {
                sys::fits_set_compression_type(self.ptr, sys::GZIP_2 as c_int, &mut status);
                // A quantize level of 0 means no quantisation: floats are stored losslessly.
                sys::fits_set_quantize_level(self.ptr, 0.0, &mut status);
                let mut dims: [c_long; 1] = [t.max(1) as c_long];
                sys::fits_set_tile_dim(self.ptr, 1, dims.as_mut_ptr(), &mut status);
            },
            None => unsafe {
                sys::fits_set_compression_type(self.ptr, 0, &mut status);
            },
        }
        check(status)
    }

    /// Appends a 1-d image HDU of `n` pixels with `bitpix` (−64, −32, 32, 64) named `extname`.
    pub fn create_image_1d(&mut self, extname: &str, bitpix: c_int, n: i64) -> Result<(), String> {
        let mut status = 0;
        let mut naxes: [c_long; 1] = [n as c_long];
        unsafe { sys::ffcrim(self.ptr, bitpix, 1, naxes.as_mut_ptr(), &mut status) };
        check(status)?;
        self.write_key_str("EXTNAME", extname)
    }

    /// Writes a string keyword into the current HDU.
    pub fn write_key_str(&mut self, key: &str, value: &str) -> Result<(), String> {
        let k = cstring(key)?;
        let v = cstring(value)?;
        let mut status = 0;
        unsafe {
            sys::ffpkys(
                self.ptr,
                k.as_ptr(),
                v.as_ptr(),
                std::ptr::null(),
                &mut status,
            )
        };
        check(status)
    }

    /// Writes `data` into the current image HDU from zero-offset element `first`.
    pub fn write_pix_f64(&mut self, first: i64, data: &[f64]) -> Result<(), String> {
        self.write_pix_raw(
            first,
            sys::TDOUBLE as c_int,
            data.as_ptr() as *mut c_void,
            data.len(),
        )
    }

    /// Writes `data` into the current image HDU from zero-offset element `first`.
    pub fn write_pix_i32(&mut self, first: i64, data: &[i32]) -> Result<(), String> {
        self.write_pix_raw(
            first,
            sys::TINT as c_int,
            data.as_ptr() as *mut c_void,
            data.len(),
        )
    }

    fn write_pix_raw(
        &mut self,
        first: i64,
        dtype: c_int,
        data: *mut c_void,
        n: usize,
    ) -> Result<(), String> {
        if n == 0 {
            return Ok(());
        }
        let mut status = 0;
        // SAFETY: cfitsio reads `n` elements of `dtype` from `data`.
        unsafe { sys::ffppr(self.ptr, dtype, first + 1, n as i64, data, &mut status) };
        check(status)
    }

    /// Flushes and closes the file, reporting any error (dropping closes silently).
    pub fn close(self) -> Result<(), String> {
        let mut status = 0;
        let ptr = self.ptr;
        std::mem::forget(self);
        unsafe { sys::ffclos(ptr, &mut status) };
        check(status)
    }
}
