//! The expression language of equations plants: a lexer and a precedence-climbing parser
//! from text to a syntax tree whose every node keeps its byte range in the text, so that a
//! problem is reported at the character (the config layer turns the range into
//! file:line:column).
//!
//! Grammar (whitespace is free; `#` starts nothing — comments belong to the TOML around):
//!
//! ```text
//! equation := lhs "=" expr
//! lhs      := "d" NAME "/dt" | "d(" NAME ")/dt"      (continuous time: dx/dt)
//!           | NAME "⁺" | NAME "+"                      (discrete time: x⁺, the next value)
//!           | NAME                                     (a definition: a named intermediate)
//! expr     := term (("+" | "-") term)*
//! term     := unary (("*" | "/") unary)*
//! unary    := ("-" | "+") unary | power
//! power    := atom (("^" | "**") unary)?               (right-associative: 2^3^2 = 2^9)
//! atom     := NUMBER | NAME | NAME "[" INTEGER "]" | NAME "(" expr ("," expr)* ")" | "(" expr ")"
//! NAME     := letter (letter | digit | "_")* "⁺"?      (letters include Greek: θ, ω, δ)
//! NUMBER   := digits ["." digits] [("e" | "E") ["+" | "-"] digits]  |  "." digits …
//! ```
//!
//! `-x^2` is −(x²); `a/b*c` is (a/b)·c; operations are evaluated in exactly the order written
//! (left to right within a precedence level), which is what makes an equations plant give the
//! bits of a hand-written one whose code does the same operations.
//!
//! Limits (each refused with its own error, never a stack overflow): an expression is at most
//! [`MAX_LEN`] bytes, and its syntax tree at most [`MAX_DEPTH`] levels deep — every pair of
//! parentheses, function call, sign, power and every further term of a sum or product is a
//! level (`a + b + c` is `(a + b) + c`, two levels). Deeper expressions are split into
//! definitions (`name = …`), which the lowering limits the same way ([`MAX_DEPTH`] counted
//! through the definitions an expression uses).

use std::fmt;
use std::ops::Range;

/// The longest expression read (bytes): 1 MiB.
pub(crate) const MAX_LEN: usize = 1 << 20;

/// The deepest syntax tree accepted (see the module doc): deep enough for any expression
/// written by hand or generated term by term with definitions, shallow enough that parsing,
/// lowering and dropping it stay far inside a 2 MiB thread stack (debug builds included).
pub(crate) const MAX_DEPTH: usize = 256;

/// The error for an expression nested deeper than [`MAX_DEPTH`], at `span`.
pub(crate) fn too_deep(span: Range<usize>) -> ExprError {
    ExprError::new(
        span,
        format!(
            "the expression nests more than {MAX_DEPTH} levels deep (each pair of parentheses, \
             function call, sign, power and each further term of a sum or product is a level)"
        ),
    )
    .with_help(
        "split it into definitions, e.g. \"s1 = a + b + c\", then use s1 (definitions are \
         equations `name = …` in the same list)",
    )
}

/// A parsed expression: its node and where it is in the text (byte offsets).
#[derive(Clone, Debug, PartialEq)]
pub struct Expr {
    pub node: Node,
    pub span: Range<usize>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Node {
    Number(f64),
    /// A name: a state, input, parameter, definition, constant or signal.
    Name(String),
    /// `name[i]`: component i (0-based) of a vector signal (r, δ, y).
    Index(String, usize),
    /// `name(args)`, the name's span being the call's start.
    Call(String, Vec<Expr>),
    Neg(Box<Expr>),
    Binary(BinOp, Box<Expr>, Box<Expr>),
}

/// A problem in an expression: where (byte range in the text) and what was expected.
#[derive(Clone, Debug, PartialEq)]
pub struct ExprError {
    pub span: Range<usize>,
    pub message: String,
    pub help: Option<String>,
}

impl ExprError {
    pub fn new(span: Range<usize>, message: impl Into<String>) -> Self {
        Self {
            span,
            message: message.into(),
            help: None,
        }
    }

    pub(crate) fn with_help(mut self, help: impl Into<String>) -> Self {
        self.help = Some(help.into());
        self
    }
}

impl fmt::Display for ExprError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "at {}: {}", self.span.start, self.message)
    }
}

#[derive(Clone, Debug, PartialEq)]
enum Tok {
    Num(f64),
    Name(String),
    Op(char),
    /// `**`
    Pow,
    LParen,
    RParen,
    LBracket,
    RBracket,
    Comma,
    Eq,
    End,
}

impl Tok {
    fn describe(&self) -> String {
        match self {
            Tok::Num(x) => format!("the number {x}"),
            Tok::Name(n) => format!("the name `{n}`"),
            Tok::Op(c) => format!("`{c}`"),
            Tok::Pow => "`**`".into(),
            Tok::LParen => "`(`".into(),
            Tok::RParen => "`)`".into(),
            Tok::LBracket => "`[`".into(),
            Tok::RBracket => "`]`".into(),
            Tok::Comma => "`,`".into(),
            Tok::Eq => "`=`".into(),
            Tok::End => "the end of the expression".into(),
        }
    }
}

/// The superscript plus that marks a next value (x⁺).
pub(crate) const NEXT_MARK: char = '⁺';

fn is_name_start(c: char) -> bool {
    c.is_alphabetic() || c == '_'
}

fn is_name_char(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Splits `text` into tokens with their byte ranges.
fn lex(text: &str) -> Result<Vec<(Tok, Range<usize>)>, ExprError> {
    let mut out = Vec::new();
    let mut it = text.char_indices().peekable();
    while let Some(&(i, c)) = it.peek() {
        if c.is_whitespace() {
            it.next();
            continue;
        }
        if c.is_ascii_digit()
            || (c == '.' && text[i + 1..].starts_with(|d: char| d.is_ascii_digit()))
        {
            let mut end = i;
            let bytes = text.as_bytes();
            while end < text.len() && bytes[end].is_ascii_digit() {
                end += 1;
            }
            if end < text.len() && bytes[end] == b'.' {
                end += 1;
                while end < text.len() && bytes[end].is_ascii_digit() {
                    end += 1;
                }
            }
            if end < text.len() && (bytes[end] == b'e' || bytes[end] == b'E') {
                let mut e = end + 1;
                if e < text.len() && (bytes[e] == b'+' || bytes[e] == b'-') {
                    e += 1;
                }
                if e < text.len() && bytes[e].is_ascii_digit() {
                    while e < text.len() && bytes[e].is_ascii_digit() {
                        e += 1;
                    }
                    end = e;
                } else {
                    return Err(ExprError::new(
                        end..e.min(text.len()).max(end + 1),
                        "expected the digits of an exponent after `e`, e.g. 1e-3",
                    ));
                }
            }
            let lit = &text[i..end];
            let x: f64 = lit
                .parse()
                .ok()
                .filter(|x: &f64| x.is_finite())
                .ok_or_else(|| ExprError::new(i..end, format!("`{lit}` is not a finite number")))?;
            out.push((Tok::Num(x), i..end));
            while it.peek().is_some_and(|&(j, _)| j < end) {
                it.next();
            }
            continue;
        }
        if is_name_start(c) {
            let mut end = i;
            while let Some(&(j, d)) = it.peek() {
                if is_name_char(d) {
                    end = j + d.len_utf8();
                    it.next();
                } else {
                    break;
                }
            }
            if let Some(&(j, NEXT_MARK)) = it.peek() {
                end = j + NEXT_MARK.len_utf8();
                it.next();
            }
            out.push((Tok::Name(text[i..end].to_string()), i..end));
            continue;
        }
        it.next();
        let one = i..i + c.len_utf8();
        let tok = match c {
            '+' | '-' | '/' | '^' => Tok::Op(c),
            '*' => {
                if let Some(&(_, '*')) = it.peek() {
                    it.next();
                    out.push((Tok::Pow, i..i + 2));
                    continue;
                }
                Tok::Op('*')
            }
            '·' | '×' => Tok::Op('*'),
            '−' => Tok::Op('-'),
            '(' => Tok::LParen,
            ')' => Tok::RParen,
            '[' => Tok::LBracket,
            ']' => Tok::RBracket,
            ',' => Tok::Comma,
            '=' => Tok::Eq,
            _ => {
                return Err(ExprError::new(
                    one,
                    format!(
                        "unexpected character `{c}`: expected a number, a name, an operator \
                         (+ - * / ^) or a parenthesis"
                    ),
                ));
            }
        };
        out.push((tok, one));
    }
    out.push((Tok::End, text.len()..text.len()));
    Ok(out)
}

struct Parser {
    toks: Vec<(Tok, Range<usize>)>,
    pos: usize,
    /// Nested calls of [`Parser::unary`] under way (bounded by [`MAX_DEPTH`], so that the
    /// recursive descent never runs out of stack).
    nest: usize,
}

/// A parsed sub-expression with the depth of its tree.
type Parsed = Result<(Expr, usize), ExprError>;

impl Parser {
    fn peek(&self) -> &Tok {
        &self.toks[self.pos].0
    }

    fn span(&self) -> Range<usize> {
        self.toks[self.pos].1.clone()
    }

    fn bump(&mut self) -> (Tok, Range<usize>) {
        let t = self.toks[self.pos].clone();
        if self.pos + 1 < self.toks.len() {
            self.pos += 1;
        }
        t
    }

    fn unexpected(&self, expected: &str) -> ExprError {
        let sp = self.span();
        let sp = if sp.is_empty() {
            sp.start..sp.start + 1
        } else {
            sp
        };
        ExprError::new(
            sp,
            format!("expected {expected}, found {}", self.peek().describe()),
        )
    }

    fn expr(&mut self) -> Parsed {
        let mut lhs = self.term()?;
        while let Tok::Op(c @ ('+' | '-')) = *self.peek() {
            self.bump();
            let rhs = self.term()?;
            let op = if c == '+' { BinOp::Add } else { BinOp::Sub };
            lhs = binary(op, lhs, rhs)?;
        }
        Ok(lhs)
    }

    fn term(&mut self) -> Parsed {
        let mut lhs = self.unary()?;
        while let Tok::Op(c @ ('*' | '/')) = *self.peek() {
            self.bump();
            let rhs = self.unary()?;
            let op = if c == '*' { BinOp::Mul } else { BinOp::Div };
            lhs = binary(op, lhs, rhs)?;
        }
        Ok(lhs)
    }

    /// Every nested sub-expression is parsed through here: the nesting is counted.
    fn unary(&mut self) -> Parsed {
        if self.nest >= MAX_DEPTH {
            let sp = self.span();
            return Err(too_deep(sp.start..sp.end.max(sp.start + 1)));
        }
        self.nest += 1;
        let r = self.unary_inner();
        self.nest -= 1;
        r
    }

    fn unary_inner(&mut self) -> Parsed {
        match *self.peek() {
            Tok::Op('-') => {
                let (_, sp) = self.bump();
                let (inner, d) = self.unary()?;
                let span = sp.start..inner.span.end;
                deeper(
                    Expr {
                        node: Node::Neg(Box::new(inner)),
                        span,
                    },
                    d,
                )
            }
            Tok::Op('+') => {
                self.bump();
                self.unary()
            }
            _ => self.power(),
        }
    }

    fn power(&mut self) -> Parsed {
        let base = self.atom()?;
        if matches!(self.peek(), Tok::Op('^') | Tok::Pow) {
            self.bump();
            let exponent = self.unary()?;
            return binary(BinOp::Pow, base, exponent);
        }
        Ok(base)
    }

    fn atom(&mut self) -> Parsed {
        let (tok, sp) = (self.peek().clone(), self.span());
        match tok {
            Tok::Num(x) => {
                self.bump();
                Ok((
                    Expr {
                        node: Node::Number(x),
                        span: sp,
                    },
                    1,
                ))
            }
            Tok::LParen => {
                self.bump();
                let (inner, d) = self.expr()?;
                if *self.peek() != Tok::RParen {
                    return Err(self
                        .unexpected("`)` to close the `(`")
                        .with_help("every `(` needs its `)`"));
                }
                let (_, close) = self.bump();
                Ok((
                    Expr {
                        node: inner.node,
                        span: sp.start..close.end,
                    },
                    d,
                ))
            }
            Tok::Name(name) => {
                self.bump();
                match self.peek() {
                    Tok::LParen => {
                        self.bump();
                        let mut args = Vec::new();
                        let mut depth = 0;
                        if *self.peek() == Tok::RParen {
                            return Err(self.unexpected(&format!("the arguments of `{name}`")));
                        }
                        loop {
                            let (a, d) = self.expr()?;
                            args.push(a);
                            depth = depth.max(d);
                            match self.peek() {
                                Tok::Comma => {
                                    self.bump();
                                }
                                Tok::RParen => break,
                                _ => {
                                    return Err(self.unexpected(&format!(
                                        "`,` or `)` in the arguments of `{name}`"
                                    )));
                                }
                            }
                        }
                        let (_, close) = self.bump();
                        deeper(
                            Expr {
                                node: Node::Call(name, args),
                                span: sp.start..close.end,
                            },
                            depth,
                        )
                    }
                    Tok::LBracket => {
                        self.bump();
                        let (itok, isp) = self.bump();
                        let index = match itok {
                            Tok::Num(x) if x >= 0.0 && x.fract() == 0.0 && x < 1e6 => x as usize,
                            other => {
                                return Err(ExprError::new(
                                    isp,
                                    format!(
                                        "expected a whole number ≥ 0 as the index of `{name}`, found {}",
                                        other.describe()
                                    ),
                                ));
                            }
                        };
                        if *self.peek() != Tok::RBracket {
                            return Err(self.unexpected("`]`"));
                        }
                        let (_, close) = self.bump();
                        Ok((
                            Expr {
                                node: Node::Index(name, index),
                                span: sp.start..close.end,
                            },
                            1,
                        ))
                    }
                    _ => Ok((
                        Expr {
                            node: Node::Name(name),
                            span: sp,
                        },
                        1,
                    )),
                }
            }
            _ => Err(self.unexpected("a number, a name, `-` or `(`")),
        }
    }
}

/// `e` over children of depth `below`, refused beyond [`MAX_DEPTH`].
fn deeper(e: Expr, below: usize) -> Parsed {
    if below >= MAX_DEPTH {
        return Err(too_deep(e.span.clone()));
    }
    Ok((e, below + 1))
}

fn binary(op: BinOp, (lhs, dl): (Expr, usize), (rhs, dr): (Expr, usize)) -> Parsed {
    if dl >= MAX_DEPTH && dl >= dr {
        // A long sum or product: the term that makes it too deep.
        return Err(too_deep(rhs.span.clone()));
    }
    let span = lhs.span.start..rhs.span.end;
    deeper(
        Expr {
            node: Node::Binary(op, Box::new(lhs), Box::new(rhs)),
            span,
        },
        dl.max(dr),
    )
}

/// Refuses a text longer than [`MAX_LEN`] before reading it.
fn check_len(text: &str) -> Result<(), ExprError> {
    if text.len() > MAX_LEN {
        return Err(ExprError::new(
            0..1,
            format!(
                "the expression is {} bytes long, more than the {MAX_LEN} bytes (1 MiB) read",
                text.len()
            ),
        )
        .with_help("split it into definitions (equations `name = …` in the same list)"));
    }
    Ok(())
}

/// Parses a whole expression.
pub(crate) fn parse_expr(text: &str) -> Result<Expr, ExprError> {
    check_len(text)?;
    let toks = lex(text)?;
    let mut p = Parser {
        toks,
        pos: 0,
        nest: 0,
    };
    if *p.peek() == Tok::End {
        return Err(ExprError::new(
            0..text.len().max(1),
            "expected an expression, found nothing",
        ));
    }
    let (e, _) = p.expr()?;
    if *p.peek() != Tok::End {
        let msg = if *p.peek() == Tok::Eq {
            "an operator (+ - * / ^) or the end of the expression (only one `=` per equation)"
        } else if matches!(p.peek(), Tok::Num(_) | Tok::Name(_) | Tok::LParen) {
            "an operator (+ - * / ^) between the two operands (write `2*x`, not `2 x`)"
        } else {
            "an operator (+ - * / ^) or the end of the expression"
        };
        return Err(p.unexpected(msg));
    }
    Ok(e)
}

/// What an equation's left-hand side says.
#[derive(Clone, Debug, PartialEq)]
pub enum Target {
    /// `dx/dt = …`
    Derivative(String),
    /// `x⁺ = …`
    Next(String),
    /// `name = …`: a definition.
    Define(String),
}

/// One equation: what it defines (with the span of the name) and its right-hand side.
#[derive(Clone, Debug, PartialEq)]
pub struct Equation {
    pub target: Target,
    pub target_span: Range<usize>,
    pub rhs: Expr,
}

/// Parses `lhs = rhs` (see the module doc for the forms of lhs).
pub(crate) fn parse_equation(text: &str) -> Result<Equation, ExprError> {
    check_len(text)?;
    let Some(eq) = text.find('=') else {
        return Err(ExprError::new(
            0..text.len().max(1),
            "expected an equation `lhs = rhs`, found no `=`",
        )
        .with_help("e.g. \"dv/dt = (F - b*v)/m\" (continuous time), \"p⁺ = p + h*v\" (discrete time) or \"s = sin(theta)\" (a definition)"));
    };
    let lhs = &text[..eq];
    let start = lhs.len() - lhs.trim_start().len();
    let trimmed = lhs.trim();
    let lspan = start..start + trimmed.len();
    let bad_lhs = || {
        ExprError::new(
            if lspan.is_empty() { 0..1 } else { lspan.clone() },
            format!(
                "expected `dNAME/dt`, `NAME⁺` (or `NAME+`) or `NAME` before `=`, found `{trimmed}`"
            ),
        )
        .with_help("dx/dt = … gives a state's derivative (continuous time), x⁺ = … its next value (discrete time), name = … defines an intermediate quantity")
    };
    let is_name = |s: &str| {
        let mut cs = s.chars();
        cs.next().is_some_and(is_name_start) && cs.all(is_name_char)
    };
    let (target, tspan) = if let Some(inner) = trimmed.strip_suffix("/dt").map(str::trim_end) {
        let (name, off) = if let Some(rest) = inner.strip_prefix("d(") {
            (rest.strip_suffix(')').map(str::trim).unwrap_or(""), 2)
        } else if let Some(rest) = inner.strip_prefix('d') {
            (rest, 1)
        } else {
            ("", 0)
        };
        if !is_name(name) {
            return Err(bad_lhs());
        }
        let s = lspan.start + off + inner[off..].find(name).unwrap_or(0);
        (Target::Derivative(name.to_string()), s..s + name.len())
    } else if let Some(name) = trimmed
        .strip_suffix(NEXT_MARK)
        .or_else(|| trimmed.strip_suffix('+'))
        .map(str::trim_end)
    {
        if !is_name(name) {
            return Err(bad_lhs());
        }
        (
            Target::Next(name.to_string()),
            lspan.start..lspan.start + name.len(),
        )
    } else if is_name(trimmed) {
        (Target::Define(trimmed.to_string()), lspan.clone())
    } else {
        return Err(bad_lhs());
    };
    let rhs_text = &text[eq + 1..];
    let rhs = parse_expr(rhs_text).map_err(|e| {
        let off = eq + 1;
        ExprError {
            span: e.span.start + off..e.span.end + off,
            ..e
        }
    })?;
    let rhs = shift(rhs, eq + 1);
    Ok(Equation {
        target,
        target_span: tspan,
        rhs,
    })
}

/// The expression with every span moved by `off` bytes.
pub(crate) fn shift(e: Expr, off: usize) -> Expr {
    let node = match e.node {
        Node::Call(n, args) => Node::Call(n, args.into_iter().map(|a| shift(a, off)).collect()),
        Node::Neg(a) => Node::Neg(Box::new(shift(*a, off))),
        Node::Binary(op, a, b) => {
            Node::Binary(op, Box::new(shift(*a, off)), Box::new(shift(*b, off)))
        }
        other => other,
    };
    Expr {
        node,
        span: e.span.start + off..e.span.end + off,
    }
}

/// Whether `s` is a valid name (for states, inputs, parameters).
pub(crate) fn is_valid_name(s: &str) -> bool {
    let mut cs = s.chars();
    cs.next().is_some_and(is_name_start) && cs.all(is_name_char)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn show(e: &Expr) -> String {
        match &e.node {
            Node::Number(x) => format!("{x}"),
            Node::Name(n) => n.clone(),
            Node::Index(n, i) => format!("{n}[{i}]"),
            Node::Call(n, a) => {
                format!("{n}({})", a.iter().map(show).collect::<Vec<_>>().join(", "))
            }
            Node::Neg(a) => format!("(-{})", show(a)),
            Node::Binary(op, a, b) => {
                let o = match op {
                    BinOp::Add => "+",
                    BinOp::Sub => "-",
                    BinOp::Mul => "*",
                    BinOp::Div => "/",
                    BinOp::Pow => "^",
                };
                format!("({} {o} {})", show(a), show(b))
            }
        }
    }

    #[test]
    fn precedence_and_associativity_are_the_usual_ones() {
        for (text, want) in [
            ("a + b*c", "(a + (b * c))"),
            ("a/b*c", "((a / b) * c)"),
            ("-x^2", "(-(x ^ 2))"),
            ("2^3^2", "(2 ^ (3 ^ 2))"),
            ("2**-1", "(2 ^ (-1))"),
            ("a - b - c", "((a - b) - c)"),
            ("-k/m*p - b/m*q", "((((-k) / m) * p) - ((b / m) * q))"),
            ("atan2(y, x) + r[1]", "(atan2(y, x) + r[1])"),
            ("1.5e-3*θ⁺", "(0.0015 * θ⁺)"),
            ("(a+b)*c", "((a + b) * c)"),
        ] {
            assert_eq!(show(&parse_expr(text).unwrap()), want, "{text}");
        }
    }

    #[test]
    fn errors_point_at_the_character_and_say_what_was_expected() {
        for (text, at, says) in [
            (
                "a + * b",
                4,
                "expected a number, a name, `-` or `(`, found `*`",
            ),
            ("sin(x", 5, "expected `,` or `)` in the arguments of `sin`"),
            ("(a + b", 6, "expected `)` to close the `(`"),
            ("2 x", 2, "between the two operands"),
            ("a $ b", 2, "unexpected character `$`"),
            ("1e+", 1, "digits of an exponent"),
            ("r[-1]", 2, "whole number ≥ 0 as the index"),
            ("", 0, "found nothing"),
        ] {
            let e = parse_expr(text).unwrap_err();
            assert_eq!(e.span.start, at, "{text}: {e:?}");
            assert!(e.message.contains(says), "{text}: {}", e.message);
        }
    }

    #[test]
    fn equations_name_their_target_and_keep_offsets() {
        let e = parse_equation("dv/dt = (F - b*v)/m").unwrap();
        assert_eq!(e.target, Target::Derivative("v".into()));
        assert_eq!(e.target_span, 1..2);
        assert_eq!(e.rhs.span, 8..19);
        let e = parse_equation(" d(theta)/dt = omega").unwrap();
        assert_eq!(e.target, Target::Derivative("theta".into()));
        assert_eq!(e.target_span, 3..8);
        let e = parse_equation("p⁺ = p + h*q").unwrap();
        assert_eq!(e.target, Target::Next("p".into()));
        let e = parse_equation("p+ = p + h*q").unwrap();
        assert_eq!(e.target, Target::Next("p".into()));
        let e = parse_equation("s = sin(theta)").unwrap();
        assert_eq!(e.target, Target::Define("s".into()));
        let err = parse_equation("dv/dt = (F - b*v)/").unwrap_err();
        assert_eq!(err.span.start, 18, "{err:?}");
        let err = parse_equation("2v = 1").unwrap_err();
        assert!(err.message.contains("expected `dNAME/dt`"), "{err:?}");
        assert!(parse_equation("v").unwrap_err().message.contains("no `=`"));
    }
}
